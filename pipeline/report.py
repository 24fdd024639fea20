"""The results report: the paper's Table 1 layout with our numbers beside the paper's.

Inputs are the small metrics files the stages write (reports/eval/<run>.json,
reports/labels/<pair>-<method>.json) and the paper's numbers kept as data in
reports/paper_results.json (transcribed from the paper, see its ``_about``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# (label method, reward model, policy algorithm) -> the paper's column name
METHOD_COLUMNS = {
    ("scripted", "pt", "iql"): "PT",
    ("scripted", "pt_semi", "iql"): "PT+Semi",
    ("scripted", "none", "ipl"): "IPL",
    ("similarity", "pt", "iql"): "PT+Sim",
    ("cpa", "pt", "iql"): "PT+CPA",
    ("cpa", "rpt", "iql"): "RPT+CPA",
    ("cpa", "none", "ipl"): "IPL+CPA",
}
CONTROL_COLUMN = "Control (no labels)"
COLUMN_ORDER = ["PT", "PT+Semi", "IPL", "PT+Sim", "PT+CPA", "RPT+CPA", "IPL+CPA", CONTROL_COLUMN]


@dataclass(frozen=True)
class RunResult:
    pair: str  # "<source>-><target>"
    column: str
    success: list[float]  # per seed, in [0, 1]

    @property
    def mean(self) -> float:
        return sum(self.success) / len(self.success)

    @property
    def std(self) -> float:
        m = self.mean
        return math.sqrt(sum((s - m) ** 2 for s in self.success) / len(self.success))


def column_for(labels: str, reward: str, policy: str) -> str:
    return METHOD_COLUMNS.get((labels, reward, policy), f"{reward.upper()}+{labels}/{policy}")


def read_json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _cell(mean: float | None, std: float | None) -> str:
    return "—" if mean is None else f"{mean:.1f} ± {std:.1f}"


def _paper_cell(paper_row: dict, column: str) -> str:
    value = paper_row.get(column) if paper_row else None
    return "—" if value is None else f"{value[0]:.1f} ± {value[1]:.1f}"


def results_table(
    results: list[RunResult], cpa_accuracy: dict[str, float], paper: dict[str, Any]
) -> str:
    """Markdown table: one row per pair, each cell `ours (paper)`, success in percent."""
    rows_paper = paper["table1_main"]["rows"]
    columns = [c for c in COLUMN_ORDER if any(r.column == c for r in results)]
    columns += sorted({r.column for r in results} - set(columns))
    pairs = sorted({r.pair for r in results} | set(cpa_accuracy))
    header = "| pair | " + " | ".join(columns) + " | CPA acc. |"
    lines = [header, "|" + " --- |" * (len(columns) + 2)]
    by_key = {(r.pair, r.column): r for r in results}
    sums: dict[str, list[float]] = {c: [] for c in columns}
    for pair in pairs:
        paper_row = rows_paper.get(pair, {})
        cells = []
        for column in columns:
            run = by_key.get((pair, column))
            ours = _cell(100 * run.mean, 100 * run.std) if run else "—"
            if run:
                sums[column].append(100 * run.mean)
            cells.append(f"{ours} ({_paper_cell(paper_row, column)})")
        acc = cpa_accuracy.get(pair)
        paper_acc = paper_row.get("CPA_acc")
        acc_cell = ("—" if acc is None else f"{100 * acc:.1f}") + (f" ({paper_acc:.1f})" if paper_acc else "")
        lines.append(f"| {pair} | " + " | ".join(cells) + f" | {acc_cell} |")
    averages = ["—" if not v else f"{sum(v) / len(v):.1f}" for v in (sums[c] for c in columns)]
    lines.append("| average (ours) | " + " | ".join(averages) + " | |")
    return "\n".join(lines)
