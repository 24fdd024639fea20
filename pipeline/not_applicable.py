"""Table cells that cannot be trained, carried through the DAG as records instead of models.

dvc.yaml crosses every column with every (source, target) pair of the params (DVC cannot filter a
matrix), so some members get a label set that the labels stage marked ``applicable: false``: a
cross-suite pair (Meta-World x Robomimic), or PT+Sim across observation sizes. Each later stage of
such a cell writes, in place of its output, the record ``{"run", "applicable": false, "reason"}``:

- reward: ``data/rewards/<run>/not_applicable.json`` and ``reports/rewards/<run>.json``;
- policy, ipl: ``data/policies/<run>/not_applicable.json`` and a learning curve without points;
- evaluate: ``reports/eval/<run>.json``.

So the DAG completes and the report shows the reason; the config lists no cross-suite cell at all.
"""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.artifacts import Store
from pipeline.atomic import atomic_dir, atomic_write_text

MARKER = "not_applicable.json"


def label_set_reason(labels: Store) -> str | None:
    """Why a label set is not applicable (the labels stage's verdict), or None."""
    if labels.attrs.get("applicable", True) is False:
        return str(labels.attrs.get("reason", "not applicable"))
    return None


def folder_reason(folder: Path | str) -> str | None:
    """Why a reward or policy folder holds a record rather than a model, or None."""
    marker = Path(folder) / MARKER
    return json.loads(marker.read_text())["reason"] if marker.is_file() else None


def record(run: str, reason: str) -> dict:
    return {"run": run, "applicable": False, "reason": reason}


def write_folder(folder: Path | str, run: str, reason: str) -> None:
    """The folder output (rewards or policy) of a cell that is not applicable, swapped in whole."""
    with atomic_dir(folder) as tmp:
        (tmp / MARKER).write_text(json.dumps(record(run, reason), indent=2) + "\n")


def write_metrics(path: Path | str, run: str, reason: str) -> None:
    atomic_write_text(path, json.dumps(record(run, reason), indent=2) + "\n")

