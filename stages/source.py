"""source@<task>: M expert/random trajectories of a source task with pairwise scripted labels."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors


def source(
    task: str = typer.Argument(..., help="task of any suite, e.g. faucet-close (Meta-World v3) or square-mh (Robomimic)"),
    out: Path = typer.Option(None, help="output store (default data/source/<task>.zarr)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Collect the source preference dataset of TASK with its suite's collector (params: seed, source;
    robomimic for Robomimic tasks)."""
    from pipeline.runners.source import SourcePaths, run

    with friendly_errors():
        cfg = config(params)
        typer.echo(run(cfg, SourcePaths(task, out or Path(f"data/source/{task}.zarr"))))
