"""target@<task>: the target task's offline dataset and candidate segment set."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.artifacts import write_store
from pipeline.collect.pebble_curve import write_learning_curve
from pipeline.collect.scripted import collect_scripted
from pipeline.config import to_params
from pipeline.envs.metaworld import check_task
from pipeline.envs.robomimic import is_robomimic_task
from stages.common import PARAMS_OPTION, config, friendly_errors


def target(
    task: str = typer.Argument(..., help="Meta-World v3 task name, e.g. window-open"),
    out: Path = typer.Option(None, help="output store (default data/target/<task>.zarr)"),
    curve: Path = typer.Option(None, help="PEBBLE learning curve TSV (pebble default: reports/pebble/<task>.tsv; "
                               "given with the scripted collector, a header-only file so DVC finds the plot)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Collect the target offline dataset of TASK with the configured collector (params: seed, target;
    sac for PEBBLE)."""
    with friendly_errors():
        cfg = config(params)
        if not is_robomimic_task(task):
            check_task(task)
        out = out or Path(f"data/target/{task}.zarr")
        pebble = cfg.target.collector == "pebble" and not is_robomimic_task(task)
        if is_robomimic_task(task):  # issue 7: robosuite MH demos, generated or from a real hdf5
            from pipeline.collect.robomimic_hdf5 import collect_robomimic_hdf5
            from pipeline.collect.robomimic_mh import collect_scripted_mh

            if cfg.robomimic.collector == "robomimic_hdf5":
                arrays, attrs = collect_robomimic_hdf5(task, cfg)
            else:
                arrays, attrs = collect_scripted_mh(task, cfg, Path(f"data/robomimic/{task}.hdf5"))
            attrs["params"] = {"seed": cfg.seed, "robomimic": to_params(cfg.robomimic)}
        elif pebble:
            from pipeline.collect.pebble import collect_pebble, remove_checkpoint  # heavy: torch

            arrays, attrs = collect_pebble(task, cfg, out)
            attrs["params"] = {"seed": cfg.seed, "target": to_params(cfg.target), "sac": to_params(cfg.sac)}
        elif cfg.target.collector == "curriculum":
            from pipeline.collect.curriculum import collect_curriculum

            arrays, attrs = collect_curriculum(task, cfg.target, cfg.seed)
            attrs["params"] = {"seed": cfg.seed, "target": to_params(cfg.target)}
        else:
            arrays, attrs = collect_scripted(task, cfg.target, cfg.seed)
            attrs["params"] = {"seed": cfg.seed, "target": to_params(cfg.target)}
        path = write_store(out, "target", arrays, attrs)
        typer.echo(f"wrote {path}: {len(arrays['actions'])} transitions, {len(arrays['segment_start'])} segments")
        if pebble or curve is not None:
            write_learning_curve(curve or Path(f"reports/pebble/{task}.tsv"), attrs.get("learning_curve", []))
        if pebble:
            remove_checkpoint(out)  # only once the store is safely in place
            typer.echo(f"  {attrs['labels']} labels, final success {attrs['final_success_rate']:.2f}, "
                       f"mean held-out reward accuracy {attrs['mean_heldout_accuracy']}")
        for level in attrs.get("levels", []):
            if "group" in level:  # Robomimic: per proficiency level and operator
                typer.echo(f"  {level['group']}: {level['demos']} demos, success {level['success_rate']:.2f}, "
                           f"mean length {level['mean_length']:.0f}")
                continue
            typer.echo(f"  {level['policy']}: success {level['success_rate']:.2f}, return {level['mean_return']:.0f}")
