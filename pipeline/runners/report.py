"""report: reports/results.md (the paper's Table 1 layout, ours beside the paper's, intervals over
seeds) and reports/results.json (the same numbers for machines)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from pipeline.atomic import atomic_write_text
from pipeline.config import Config
from pipeline.report import build_outputs


@dataclass(frozen=True)
class ReportPaths:
    reports: Path  # holds eval/, rewards/, labels/, curves/
    paper: Path  # the paper's numbers, as data
    out: Path  # Markdown report
    out_json: Path  # machine-readable results


def run(cfg: Config, paths: ReportPaths) -> str:
    """Write both reports; the summary is the Markdown report itself."""
    text, record = build_outputs(cfg, paths.reports, json.loads(paths.paper.read_text()))
    atomic_write_text(paths.out_json, json.dumps(record, indent=1, ensure_ascii=False) + "\n")
    atomic_write_text(paths.out, text)
    return text
