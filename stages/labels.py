"""labels@<source>-<target>-<method>: a label set on target segment pairs and its accuracy."""

from __future__ import annotations

from pathlib import Path
from typing import get_args

import typer

from pipeline.config import LabelMethod
from stages.common import PARAMS_OPTION, config, friendly_errors

METHODS = get_args(LabelMethod)


def labels(
    source: str = typer.Argument(..., help="source task, e.g. faucet-close"),
    target: str = typer.Argument(..., help="target task, e.g. window-open"),
    method: str = typer.Argument(..., help=f"one of {', '.join(METHODS)}"),
    source_store: Path = typer.Option(None, help="default data/source/<source>.zarr"),
    target_store: Path = typer.Option(None, help="default data/target/<target>.zarr"),
    out: Path = typer.Option(None, help="default data/labels/<source>-<target>-<method>.zarr"),
    metrics: Path = typer.Option(None, help="default reports/labels/<source>-<target>-<method>.json"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Label target pairs with METHOD (params: seed, cpa, labels.num_labels*, labels.<method>)."""
    from pipeline.labels.pairs import LabelingError
    from pipeline.runners.labels import LabelsPaths, run

    with friendly_errors():
        cfg = config(params)
        if method not in METHODS:
            raise typer.BadParameter(f"unknown method {method!r}; known: {', '.join(METHODS)}")
        name = f"{source}-{target}-{method}"
        paths = LabelsPaths(source, target, method, source_store or Path(f"data/source/{source}.zarr"),
                            target_store or Path(f"data/target/{target}.zarr"),
                            out or Path(f"data/labels/{name}.zarr"), metrics or Path(f"reports/labels/{name}.json"))
        try:
            typer.echo(run(cfg, paths))
        except LabelingError as err:
            typer.secho(f"error: {err}", fg=typer.colors.RED, err=True)
            raise typer.Exit(2) from None
