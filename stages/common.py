"""Helpers shared by the stage commands: config loading and friendly failures."""

from __future__ import annotations

import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import typer

from pipeline.artifacts import ArtifactError
from pipeline.config import Config, ConfigError, load_config
from pipeline.envs import UnknownTaskError  # any suite's, and the registry's

PARAMS_OPTION = typer.Option(Path("params.yaml"), "--params", help="params file to validate and read")


@contextmanager
def friendly_errors() -> Iterator[None]:
    """Turn the project's expected errors into one clear line and exit code 2 (no traceback)."""
    try:
        yield
    except (ConfigError, ArtifactError, UnknownTaskError) as err:
        typer.secho(f"error: {err}", fg=typer.colors.RED, err=True)
        sys.exit(2)


def config(params: Path) -> Config:
    return load_config(params)


def select_seeds(base_seed: int, seeds: str | None, num_seeds: int | None, default: list[int] | None) -> list[int] | None:
    """The seeds a stage trains: ``--num-seeds N`` (base_seed..base_seed+N-1), else ``--seeds``, else ``default``."""
    if num_seeds:
        return [base_seed + i for i in range(num_seeds)]
    return parse_seeds(seeds) if seeds else default


def parse_seeds(text: str) -> list[int]:
    """``0,1,2`` or a range ``0-4``; duplicates are an error (they would train twice the same)."""
    try:
        seeds: list[int] = []
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            seeds += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    except ValueError:
        raise typer.BadParameter(f"--seeds {text!r}: expected comma-separated integers or a range like 0-4") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise typer.BadParameter(f"--seeds {text!r}: need distinct non-negative seeds")
    return seeds
