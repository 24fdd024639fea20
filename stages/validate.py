"""validate: check params.yaml before any stage looks a key of it up (the first stage of dvc.yaml).

DVC resolves each stage's params list before running its command, so a label method that is not
one of ours (``labels.methods: [cpa, optimal]``) would be reported by DVC as a missing
``labels.optimal`` key. The labels stage depends on this stage's marker file, so DVC runs this
validation first, and the user reads our message naming ``labels.methods``.
"""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors


def validate(
    out: Path = typer.Option(None, help="marker file written when the params are valid (the DVC stage's output)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Validate the params file (types, ranges, names, cross-key checks) and do nothing else."""
    with friendly_errors():
        from pipeline.runners.validate import ValidatePaths, run

        cfg = config(params)
        typer.echo(run(cfg, ValidatePaths(params, out)))
