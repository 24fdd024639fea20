"""validate: the params file went through the schema (config loading); write the marker DVC tracks."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.atomic import atomic_write_text
from pipeline.config import Config

MARKER = "params validated\n"  # constant: a valid edit must not rerun the stages that depend on it


@dataclass(frozen=True)
class ValidatePaths:
    params: Path  # the file that was validated (named in the summary)
    out: Path | None = None  # the marker file; None: write nothing


def run(cfg: Config, paths: ValidatePaths) -> str:
    if paths.out is not None:
        atomic_write_text(paths.out, MARKER)
    return (f"{paths.params}: valid ({len(cfg.sources)} sources, {len(cfg.targets)} targets, "
            f"{len(cfg.labels.methods)} label methods)")
