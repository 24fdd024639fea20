"""Switch params.yaml between profiles: quick (profiles/quick.yaml, every key) and deltas on it (paper)."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.profiles import PROFILES_DIR, write_profile
from stages.common import friendly_errors


def profile(
    name: str = typer.Argument(..., help="quick (the default, fits a 2-core laptop) or paper (the paper's scale)"),
    params: Path = typer.Option(Path("params.yaml"), help="params file to overwrite"),
    profiles: Path = typer.Option(PROFILES_DIR, help="folder of the profiles (quick.yaml in full, the others as deltas)"),
) -> None:
    """Write profile NAME to params.yaml after validating it: quick is copied byte for byte, any other
    profile is profiles/quick.yaml deep-merged with profiles/NAME.yaml (rule: pipeline/profiles.py)."""
    with friendly_errors():
        write_profile(name, params, profiles)
        typer.echo(f"{params} now holds the {name} profile; run `dvc repro`")
