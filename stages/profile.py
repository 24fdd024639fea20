"""Switch params.yaml between the quick profile and the paper-scale profile."""

from __future__ import annotations

import shutil
from pathlib import Path

import typer

from pipeline.config import load_config
from stages.common import friendly_errors

PROFILES = Path("profiles")


def profile(
    name: str = typer.Argument(..., help="quick (the default, fits a 2-core laptop) or paper (the paper's scale)"),
    params: Path = typer.Option(Path("params.yaml"), help="params file to overwrite"),
) -> None:
    """Copy profiles/NAME.yaml over params.yaml after validating it."""
    with friendly_errors():
        source = PROFILES / f"{name}.yaml"
        if not source.is_file():
            known = sorted(p.stem for p in PROFILES.glob("*.yaml"))
            raise typer.BadParameter(f"no profile {name!r}; known: {known}")
        load_config(source)
        shutil.copyfile(source, params)
        typer.echo(f"{params} now holds the {name} profile; run `dvc repro`")
