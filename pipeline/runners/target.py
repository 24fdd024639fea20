"""target@<task>: the target task's offline dataset and candidate segment set."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.artifacts import write_store
from pipeline.collect.pebble_curve import write_learning_curve
from pipeline.config import Config
from pipeline.suites import suite_for
from pipeline.suites.collect import collect_target


@dataclass(frozen=True)
class TargetPaths:
    task: str
    out: Path  # the target store
    curve: Path | None = None  # the PEBBLE learning-curve TSV; None: reports/pebble/<task>.tsv, PEBBLE only
    data_dir: Path = Path("data")  # where a Robomimic hdf5 or a PEBBLE checkpoint is found


def run(cfg: Config, paths: TargetPaths) -> str:
    """Collect the target offline dataset with the collector its suite's params select, store it, and
    write the PEBBLE learning curve (header only for other collectors, when ``curve`` is given)."""
    pebble = suite_for(paths.task).target_collector(cfg) == "pebble"
    arrays, attrs = collect_target(paths.task, cfg, paths.out, data_dir=paths.data_dir)
    path = write_store(paths.out, "target", arrays, attrs)
    lines = [f"wrote {path}: {len(arrays['actions'])} transitions, {len(arrays['segment_start'])} segments"]
    if pebble or paths.curve is not None:
        write_learning_curve(paths.curve or Path(f"reports/pebble/{paths.task}.tsv"), attrs.get("learning_curve", []))
    if pebble:
        from pipeline.collect.pebble import remove_checkpoint  # heavy: torch

        remove_checkpoint(paths.out)  # only once the store is safely in place
        lines.append(f"  {attrs['labels']} labels, final success {attrs['final_success_rate']:.2f}, "
                     f"mean held-out reward accuracy {attrs['mean_heldout_accuracy']}")
    for level in attrs.get("levels", []):
        if "group" in level:  # Robomimic: per proficiency level and operator
            lines.append(f"  {level['group']}: {level['demos']} demos, success {level['success_rate']:.2f}, "
                         f"mean length {level['mean_length']:.0f}")
            continue
        lines.append(f"  {level['policy']}: success {level['success_rate']:.2f}, return {level['mean_return']:.0f}")
    return "\n".join(lines)
