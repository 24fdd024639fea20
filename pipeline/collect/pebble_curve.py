"""PEBBLE's learning curve as a TSV for `dvc plots` (torch-free, so the stage can write an empty
one cheaply when the scripted collector ran and DVC still finds the declared plot)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

from pipeline.atomic import atomic_write_text

CURVE_COLUMNS = ("step", "success_rate", "eval_return", "labels", "reward_accuracy")


def _cell(value: object) -> str:
    if value is None:
        return "nan"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    return str(value)


def write_learning_curve(path: Path | str, rows: Sequence[Mapping[str, object]]) -> Path:
    """One row per evaluation; ``reward_accuracy`` is the latest held-out accuracy (nan before
    the ensemble has been trained)."""
    lines = ["\t".join(CURVE_COLUMNS)] + ["\t".join(_cell(row[c]) for c in CURVE_COLUMNS) for row in rows]
    return atomic_write_text(path, "\n".join(lines) + "\n")
