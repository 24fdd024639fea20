"""report: reports/results.md, the paper's Table 1 layout with our numbers beside the paper's."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from pipeline.atomic import atomic_write_text
from pipeline.report import build_report
from stages.common import PARAMS_OPTION, config, friendly_errors


def report(
    reports: Path = typer.Option(Path("reports"), help="folder holding eval/, labels/, curves/"),
    paper: Path = typer.Option(Path("reports/paper_results.json"), help="the paper's numbers, as data"),
    out: Path = typer.Option(Path("reports/results.md"), help="Markdown report to write"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Write the results table, label accuracies, learning-curve plot and video links (params: columns,
    ipl_columns, runs, ipl_runs, sources, targets, labels.methods, eval.episodes, profile)."""
    with friendly_errors():
        cfg = config(params)
        text = build_report(cfg, reports, json.loads(paper.read_text()))
        atomic_write_text(out, text)
        typer.echo(text)
