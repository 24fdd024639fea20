"""target@<task>: the target task's offline dataset and candidate segment set."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors


def target(
    task: str = typer.Argument(..., help="task of any suite, e.g. window-open (Meta-World v3) or lift-mh (Robomimic)"),
    out: Path = typer.Option(None, help="output store (default data/target/<task>.zarr)"),
    curve: Path = typer.Option(None, help="PEBBLE learning curve TSV (pebble default: reports/pebble/<task>.tsv; "
                               "given with another collector, a header-only file so DVC finds the plot)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Collect the target offline dataset of TASK with the collector its suite's params select (params:
    seed, target, sac for PEBBLE; robomimic for Robomimic tasks)."""
    from pipeline.runners.target import TargetPaths, run

    with friendly_errors():
        cfg = config(params)
        typer.echo(run(cfg, TargetPaths(task, out or Path(f"data/target/{task}.zarr"), curve)))
