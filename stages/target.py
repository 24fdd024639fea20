"""target@<task>: the target task's offline dataset and candidate segment set."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.artifacts import write_store
from pipeline.collect.scripted import collect_scripted
from pipeline.config import to_params
from pipeline.envs.metaworld import check_task
from stages.common import PARAMS_OPTION, config, friendly_errors


def target(
    task: str = typer.Argument(..., help="Meta-World v3 task name, e.g. window-open"),
    out: Path = typer.Option(None, help="output store (default data/target/<task>.zarr)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Collect the target offline dataset of TASK with the configured collector (params: seed, target)."""
    with friendly_errors():
        cfg = config(params)
        check_task(task)
        if cfg.target.collector == "pebble":
            from pipeline.collect.pebble import collect_pebble  # heavy: torch

            arrays, attrs = collect_pebble(task, cfg, out or Path(f"data/target/{task}.zarr"))
        else:
            arrays, attrs = collect_scripted(task, cfg.target, cfg.seed)
        attrs["params"] = {"seed": cfg.seed, "target": to_params(cfg.target)}
        path = write_store(out or Path(f"data/target/{task}.zarr"), "target", arrays, attrs)
        typer.echo(f"wrote {path}: {len(arrays['actions'])} transitions, {len(arrays['segment_start'])} segments")
        for level in attrs.get("levels", []):
            typer.echo(f"  {level['policy']}: success {level['success_rate']:.2f}, return {level['mean_return']:.0f}")
