"""source@<task>: M expert/random trajectories of a source task with pairwise scripted labels."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.artifacts import write_store
from pipeline.config import Config
from pipeline.suites.collect import collect_source


@dataclass(frozen=True)
class SourcePaths:
    task: str
    out: Path  # the source store


def run(cfg: Config, paths: SourcePaths) -> str:
    """Collect the source preference dataset of the task with its suite's collector and store it."""
    arrays, attrs = collect_source(paths.task, cfg)
    path = write_store(paths.out, "source", arrays, attrs)
    return f"wrote {path}: returns {arrays['returns'].round(1).tolist()}"
