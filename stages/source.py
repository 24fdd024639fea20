"""source@<task>: M expert/random trajectories of a source task with pairwise scripted labels."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.artifacts import write_store
from pipeline.collect.source import collect_source
from pipeline.config import to_params
from pipeline.envs.metaworld import check_task
from pipeline.envs.robomimic import is_robomimic_task
from stages.common import PARAMS_OPTION, config, friendly_errors


def source(
    task: str = typer.Argument(..., help="Meta-World v3 task name, e.g. faucet-close"),
    out: Path = typer.Option(None, help="output store (default data/source/<task>.zarr)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Collect the source preference dataset of TASK (params: seed, source)."""
    with friendly_errors():
        cfg = config(params)
        if is_robomimic_task(task):  # issue 7: best MH demos + random trajectories on robosuite
            from pipeline.collect.robomimic_source import collect_robomimic_source

            arrays, attrs = collect_robomimic_source(task, cfg)
            attrs["params"] = {"seed": cfg.seed, "robomimic": to_params(cfg.robomimic)}
        else:
            check_task(task)
            arrays, attrs = collect_source(task, cfg.source, cfg.seed)
            attrs["params"] = {"seed": cfg.seed, "source": to_params(cfg.source)}
        path = write_store(out or Path(f"data/source/{task}.zarr"), "source", arrays, attrs)
        typer.echo(f"wrote {path}: returns {arrays['returns'].round(1).tolist()}")
