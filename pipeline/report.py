"""The results report: the paper's Table 1 layout with our numbers beside the paper's.

Inputs are the small metrics files the stages write (reports/eval/<run>.json,
reports/labels/<pair>-<method>.json) and the paper's numbers kept as data in
reports/paper_results.json (transcribed from the paper, see its ``_about``).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_file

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
    results: list[RunResult], cpa_accuracy: dict[str, float], paper: dict[str, Any],
    not_applicable: dict[tuple[str, str], str] | None = None,
) -> str:
    """Markdown table: one row per pair, each cell `ours (paper)`, success in percent."""
    rows_paper = paper["table1_main"]["rows"]
    present = {r.column for r in results} | {column for _, column in (not_applicable or {})}  # n/a cells show their reason
    columns = [c for c in COLUMN_ORDER if c in present] + sorted(present - set(COLUMN_ORDER))
    pairs = sorted({r.pair for r in results} | set(cpa_accuracy) | {pair for pair, _ in (not_applicable or {})})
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
            if not run and (pair, column) in (not_applicable or {}):
                ours = f"n/a: {not_applicable[(pair, column)]}"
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


def control_run_name(target: str) -> str:
    """The label-free control (IQL on a constant reward) of a target task."""
    return f"control-{target}"


def table_entries(cfg) -> list[tuple[str, str, str]]:
    """(run name, "<source>-><target>", column) of every cell, and of the control on each cell's pair."""
    cells = cfg.cells()
    named = [(name, f"{run.source}->{run.target}", column_for(run.labels, run.reward, run.policy)) for name, run in cells.items()]
    for target in sorted({run.target for run in cells.values()}):
        for source in sorted({r.source for r in cells.values() if r.target == target}):
            named.append((control_run_name(target), f"{source}->{target}", CONTROL_COLUMN))
    return named


def collect_results(cfg, reports: Path) -> tuple[list[RunResult], dict[str, float], list[str]]:
    """Read every cell's evaluation and every CPA label set's accuracy; list what is missing. A cell
    whose evaluation says ``applicable: false`` is neither (its label set gives the reason)."""
    results, missing = [], []
    all_runs = cfg.cells()
    for name, pair, column in table_entries(cfg):
        metrics = read_json(reports / "eval" / f"{name}.json")
        if metrics is None:
            missing.append(f"reports/eval/{name}.json")
        elif metrics.get("applicable", True):
            results.append(RunResult(pair=pair, column=column, success=[float(s) for s in metrics["success"]]))
    accuracy = {}
    for run in all_runs.values():
        if run.labels == "cpa":
            label_metrics = read_json(reports / "labels" / f"{run.source}-{run.target}-cpa.json")
            if label_metrics is not None and label_metrics.get("applicable", True):
                accuracy[f"{run.source}->{run.target}"] = float(label_metrics["accuracy"])
    return results, accuracy, missing


def not_applicable_cells(cfg, reports: Path) -> dict[tuple[str, str], str]:
    """(pair, column) -> reason, for the table's pairs whose label set of a method is not applicable
    (e.g. PT+Sim between tasks whose observation dimensions differ)."""
    pairs = {(r.source, r.target) for r in cfg.cells().values()}
    cells = {}
    for source, target in sorted(pairs):
        for labels in {labels for labels, _, _ in METHOD_COLUMNS}:  # each label file read once
            m = read_json(reports / "labels" / f"{source}-{target}-{labels}.json")
            if m is not None and m.get("applicable", True) is False:
                for column in (c for (l, _, _), c in METHOD_COLUMNS.items() if l == labels):
                    cells[(f"{source}->{target}", column)] = m.get("reason", "not applicable")
    return cells


def label_table(cfg, reports: Path) -> str:
    """Accuracy of every label set against the scripted oracle on the same pairs."""
    lines = ["| pair | method | labels | accuracy | ones | solver failures |", "| --- | --- | --- | --- | --- | --- |"]
    for source in cfg.sources:
        for target in cfg.targets:
            for method in cfg.labels.methods:
                m = read_json(reports / "labels" / f"{source}-{target}-{method}.json")
                if m is not None and m.get("applicable", True):
                    lines.append(
                        f"| {source}->{target} | {method} | {m['num_labels']} | {100 * m['accuracy']:.1f} | "
                        f"{100 * m['fraction_ones']:.0f}% | {m.get('solver_failures', 0)} |"
                    )
    return "\n".join(lines)


def plot_curves(cfg, reports: Path, out: Path) -> Path | None:
    """Mean success over seeds against IQL steps, one line per run, one panel per pair."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(cfg.cells()) + [control_run_name(t) for t in sorted(set(cfg.targets))]
    curves = {n: read_json(reports / "curves" / f"{n}.json") for n in names}
    curves = {n: c for n, c in curves.items() if c}
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, rows in curves.items():
        ax.plot([r["step"] for r in rows], [100 * r["success_mean"] for r in rows], label=name, marker="o", ms=3)
    ax.set_xlabel("IQL gradient steps")
    ax.set_ylabel("success rate (%)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_file(out) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return out


def video_links(cfg, reports: Path) -> list[tuple[str, str]]:
    """(file name, link relative to the report) of each table entry's video, as its evaluation
    recorded it: the report reads reports/eval (a dep of its stage), never the untracked videos folder."""
    links = {}
    for name, _, _ in table_entries(cfg):
        video = (read_json(reports / "eval" / f"{name}.json") or {}).get("video")
        if video:
            path = Path(video["path"])  # relative to where both stages run: the repository root
            links[path.name] = Path(os.path.relpath(path, reports)).as_posix()
    return sorted(links.items())


def build_report(cfg, reports: Path, paper: dict[str, Any]) -> str:
    results, accuracy, missing = collect_results(cfg, reports)
    curves_png = plot_curves(cfg, reports, reports / "plots" / "learning_curves.png")
    videos = video_links(cfg, reports)
    parts = [
        "# Results",
        "",
        f"Profile: **{cfg.profile}**. Success rate in percent, mean ± std over seeds "
        f"({cfg.eval.episodes} evaluation episodes per seed); each cell is `ours (paper)`. "
        "The paper's numbers (Table 1) are from reports/paper_results.json; the paper used "
        "Meta-World v2 with PEBBLE target datasets, 5 seeds and 1M IQL steps, so quick-profile "
        "numbers are not comparable in scale.",
        "",
        results_table(results, accuracy, paper, not_applicable_cells(cfg, reports)),
        "",
        "## Label sets",
        "",
        label_table(cfg, reports),
    ]
    similarity = reports / "similarity.md"
    if similarity.is_file():  # the similarity stage's table, under this report's heading
        body = similarity.read_text().split("\n", 1)[1].strip()
        parts += ["", "## Task similarity vs CPA accuracy (paper App. F.1)", "", body]
    if curves_png:
        parts += ["", "## Learning curves", "", f"![learning curves]({curves_png.relative_to(reports)})"]
    if videos:
        parts += ["", "## Videos", ""] + [f"- [{name}]({link})" for name, link in videos]
    if missing:
        parts += ["", "## Missing", ""] + [f"- {m} (stage not run)" for m in missing]
    return "\n".join(parts) + "\n"
