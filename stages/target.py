"""target@<task>: the target task's offline dataset and candidate segment set."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.artifacts import write_store
from pipeline.collect.pebble_curve import write_learning_curve
from pipeline.suites import suite_for
from pipeline.suites.collect import collect_target
from stages.common import PARAMS_OPTION, config, friendly_errors


def target(
    task: str = typer.Argument(..., help="task of any suite, e.g. window-open (Meta-World v3) or lift-mh (Robomimic)"),
    out: Path = typer.Option(None, help="output store (default data/target/<task>.zarr)"),
    curve: Path = typer.Option(None, help="PEBBLE learning curve TSV (pebble default: reports/pebble/<task>.tsv; "
                               "given with the scripted collector, a header-only file so DVC finds the plot)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Collect the target offline dataset of TASK with the collector its suite's params select (params:
    seed, target, sac for PEBBLE; robomimic for Robomimic tasks)."""
    with friendly_errors():
        cfg = config(params)
        out = out or Path(f"data/target/{task}.zarr")
        pebble = suite_for(task).target_collector(cfg) == "pebble"
        arrays, attrs = collect_target(task, cfg, out, data_dir=Path("data"))
        path = write_store(out, "target", arrays, attrs)
        typer.echo(f"wrote {path}: {len(arrays['actions'])} transitions, {len(arrays['segment_start'])} segments")
        if pebble or curve is not None:
            write_learning_curve(curve or Path(f"reports/pebble/{task}.tsv"), attrs.get("learning_curve", []))
        if pebble:
            from pipeline.collect.pebble import remove_checkpoint  # heavy: torch

            remove_checkpoint(out)  # only once the store is safely in place
            typer.echo(f"  {attrs['labels']} labels, final success {attrs['final_success_rate']:.2f}, "
                       f"mean held-out reward accuracy {attrs['mean_heldout_accuracy']}")
        for level in attrs.get("levels", []):
            if "group" in level:  # Robomimic: per proficiency level and operator
                typer.echo(f"  {level['group']}: {level['demos']} demos, success {level['success_rate']:.2f}, "
                           f"mean length {level['mean_length']:.0f}")
                continue
            typer.echo(f"  {level['policy']}: success {level['success_rate']:.2f}, return {level['mean_return']:.0f}")
