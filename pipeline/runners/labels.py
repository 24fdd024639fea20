"""labels@<source>-<target>-<method>: a label set on target segment pairs and its accuracy."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.artifacts import ArtifactError, read_store, target_fingerprint, write_store
from pipeline.atomic import atomic_write_text
from pipeline.config import Config
from pipeline.suites import check_task, cross_suite, suite_titles


@dataclass(frozen=True)
class LabelsPaths:
    source: str  # source task
    target: str  # target task
    method: str  # a registered label method (pipeline/labels/registry.py)
    source_store: Path
    target_store: Path
    out: Path  # the label store
    metrics: Path  # the label-accuracy JSON


def run(cfg: Config, paths: LabelsPaths) -> str:
    """Label target pairs with the method and write the store and its metrics; a pair the method
    cannot label gets an empty store marked ``applicable: false``. A method that finds no labels
    raises ``pipeline.labels.pairs.LabelingError``."""
    from pipeline.labels.methods import build_labels, label_params
    from pipeline.labels.metrics import label_metrics

    source, target, method = paths.source, paths.target, paths.method
    check_task(source), check_task(target)
    src, tgt = read_store(paths.source_store, "source"), read_store(paths.target_store, "target")
    _check_tasks(src.attrs["task"], source, tgt.attrs["task"], target)
    reason = not_applicable(method, source, target, src.attrs, tgt.attrs)
    if reason is not None:  # a documented skip, so a DVC matrix over both suites still runs
        return _write_not_applicable(paths, reason, cfg, target_fingerprint(tgt))
    label_set, clusters = build_labels(method, src, tgt, cfg)
    report = label_metrics(label_set, source, target, method)
    attrs = {"method": method, "source_task": source, "target_task": target, "clusters": clusters,
             "segment_length": int(tgt.attrs["segment_length"]), "target_fingerprint": target_fingerprint(tgt),
             "metrics": report,
             "label_convention": "1 = second preferred, 0.5 = tie; first/second index segment_start",
             "params": label_params(method, cfg)}
    path = write_store(paths.out, "labels", label_set.arrays(), attrs)
    atomic_write_text(paths.metrics, json.dumps(report, indent=2) + "\n")
    accuracy = "n/a" if report["accuracy"] is None else f"{report['accuracy']:.3f}"
    return (f"wrote {path}: {report['num_labels']} labels, accuracy {accuracy}, solver failures "
            f"{report['solver_failures']}, GW plans not converged {report['solver_not_converged']} "
            f"of {report['solver_problems']}")


def not_applicable(method: str, source: str, target: str, source_attrs: dict, target_attrs: dict) -> str | None:
    """Why ``method`` is undefined for this pair (the paper's "N/A"), or None.

    Pairs across suites (Meta-World <-> Robomimic) share no action space, so no method applies;
    within a suite a method may declare its own rule in the registry (``applicability``): PT+Sim
    needs equal observation sizes (Square 53 -> Lift 49 dims is N/A, as in the paper).
    """
    from pipeline.labels.registry import get

    if cross_suite(source, target):
        return f"{source} and {target} are from different suites ({suite_titles(source, target)}): no shared action space"
    return get(method).not_applicable_reason(source_attrs, target_attrs)


def _write_not_applicable(paths: LabelsPaths, reason: str, cfg: Config, fingerprint: str) -> str:
    """An empty label set marked ``applicable: false`` and its metrics, so the stage's outputs exist."""
    from pipeline.labels.methods import label_params

    source, target, method = paths.source, paths.target, paths.method
    empty = {name: np.zeros(0, dtype) for name, dtype in
             (("first", np.int64), ("second", np.int64), ("label", np.float32), ("raw_score", np.float64), ("oracle_label", np.float32))}
    report = {"pair": f"{source}->{target}", "method": method, "applicable": False, "reason": reason,
              "num_labels": 0, "accuracy": None}
    attrs = {"method": method, "source_task": source, "target_task": target, "applicable": False, "reason": reason,
             "target_fingerprint": fingerprint, "metrics": report, "params": label_params(method, cfg)}
    path = write_store(paths.out, "labels", empty, attrs)
    atomic_write_text(paths.metrics, json.dumps(report, indent=2) + "\n")
    return f"wrote {path}: not applicable ({reason})"


def _check_tasks(source_in_store: str, source: str, target_in_store: str, target: str) -> None:
    if source_in_store != source or target_in_store != target:
        raise ArtifactError(f"stores hold {source_in_store}->{target_in_store}, asked for {source}->{target}")
