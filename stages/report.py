"""report: reports/results.md, the paper's Table 1 layout with our numbers beside the paper's and
intervals over seeds; reports/results.json, the same numbers for machines."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors


def report(
    reports: Path = typer.Option(Path("reports"), help="folder holding eval/, rewards/, labels/, curves/"),
    paper: Path = typer.Option(Path("reports/paper_results.json"), help="the paper's numbers, as data"),
    out: Path = typer.Option(Path("reports/results.md"), help="Markdown report to write"),
    out_json: Path = typer.Option(Path("reports/results.json"), "--json", help="machine-readable results to write"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Write the results table with 95% intervals, IQM, P(> control) and the Spearman line, label
    accuracies, learning-curve plot and video links (params: columns,
    ipl_columns, runs, ipl_runs, sources, targets, labels.methods, eval.episodes, profile)."""
    from pipeline.runners.report import ReportPaths, run

    with friendly_errors():
        cfg = config(params)
        typer.echo(run(cfg, ReportPaths(reports, paper, out, out_json)))
