"""labels@<source>-<target>-<method>: a label set on target segment pairs and its accuracy."""

from __future__ import annotations

import json
from pathlib import Path
from typing import get_args

import typer

from pipeline.artifacts import read_store, target_fingerprint, write_store
from pipeline.atomic import atomic_write_text
from pipeline.config import LabelMethod
from pipeline.suites import check_task, cross_suite, suite_titles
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
    from pipeline.labels.methods import build_labels, label_params
    from pipeline.labels.metrics import label_metrics

    with friendly_errors():
        cfg = config(params)
        check_task(source), check_task(target)
        if method not in METHODS:
            raise typer.BadParameter(f"unknown method {method!r}; known: {', '.join(METHODS)}")
        name = f"{source}-{target}-{method}"
        src = read_store(source_store or Path(f"data/source/{source}.zarr"), "source")
        tgt = read_store(target_store or Path(f"data/target/{target}.zarr"), "target")
        _check_tasks(src.attrs["task"], source, tgt.attrs["task"], target)
        reason = not_applicable(method, source, target, src.attrs, tgt.attrs)
        if reason is not None:  # a documented skip, so a DVC matrix over both suites still runs
            _write_not_applicable(out or Path(f"data/labels/{name}.zarr"), metrics or Path(f"reports/labels/{name}.json"),
                                  method, source, target, reason, cfg, target_fingerprint(tgt))
            return
        try:
            label_set, clusters = build_labels(method, src, tgt, cfg)
        except LabelingError as err:
            typer.secho(f"error: {err}", fg=typer.colors.RED, err=True)
            raise typer.Exit(2) from None
        report = label_metrics(label_set, source, target, method)
        attrs = {"method": method, "source_task": source, "target_task": target, "clusters": clusters,
                 "segment_length": int(tgt.attrs["segment_length"]), "target_fingerprint": target_fingerprint(tgt),
                 "metrics": report,
                 "label_convention": "1 = second preferred, 0.5 = tie; first/second index segment_start",
                 "params": label_params(method, cfg)}
        path = write_store(out or Path(f"data/labels/{name}.zarr"), "labels", label_set.arrays(), attrs)
        metrics = atomic_write_text(metrics or Path(f"reports/labels/{name}.json"), json.dumps(report, indent=2) + "\n")
        accuracy = "n/a" if report["accuracy"] is None else f"{report['accuracy']:.3f}"
        typer.echo(f"wrote {path}: {report['num_labels']} labels, accuracy {accuracy}, solver failures "
                   f"{report['solver_failures']}, GW plans not converged {report['solver_not_converged']} "
                   f"of {report['solver_problems']}")


def not_applicable(method: str, source: str, target: str, source_attrs: dict, target_attrs: dict) -> str | None:
    """Why ``method`` is undefined for this pair (the paper's "N/A"), or None.

    Pairs across suites (Meta-World <-> Robomimic) share no action space, so no method applies;
    PT+Sim also needs equal observation sizes (Square 53 -> Lift 49 dims is N/A, as in the paper).
    """
    from pipeline.labels.similarity import not_applicable_reason

    if cross_suite(source, target):
        return f"{source} and {target} are from different suites ({suite_titles(source, target)}): no shared action space"
    if method == "similarity":
        return not_applicable_reason(source_attrs, target_attrs)
    return None


def _write_not_applicable(out: Path, metrics: Path, method: str, source: str, target: str, reason: str, cfg,
                          fingerprint: str) -> None:
    """An empty label set marked ``applicable: false`` and its metrics, so the stage's outputs exist."""
    import numpy as np

    from pipeline.labels.methods import label_params

    empty = {name: np.zeros(0, dtype) for name, dtype in
             (("first", np.int64), ("second", np.int64), ("label", np.float32), ("raw_score", np.float64), ("oracle_label", np.float32))}
    report = {"pair": f"{source}->{target}", "method": method, "applicable": False, "reason": reason,
              "num_labels": 0, "accuracy": None}
    attrs = {"method": method, "source_task": source, "target_task": target, "applicable": False, "reason": reason,
             "target_fingerprint": fingerprint, "metrics": report, "params": label_params(method, cfg)}
    path = write_store(out, "labels", empty, attrs)
    atomic_write_text(metrics, json.dumps(report, indent=2) + "\n")
    typer.echo(f"wrote {path}: not applicable ({reason})")


def _check_tasks(source_in_store: str, source: str, target_in_store: str, target: str) -> None:
    from pipeline.artifacts import ArtifactError

    if source_in_store != source or target_in_store != target:
        raise ArtifactError(f"stores hold {source_in_store}->{target_in_store}, asked for {source}->{target}")
