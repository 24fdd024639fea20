"""The base of every params section (pipeline/config.py, and the label methods' groups in
pipeline/labels/registry.py): immutable, no unknown keys, no type coercion surprises, no NaN or inf."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """Base of every config section: immutable, no unknown keys, no type coercion surprises, no NaN or inf."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)
