"""Params profiles: ``profiles/quick.yaml`` holds every key, every other profile only its differences.

``params.yaml`` is what ``dvc repro`` reads, so it is always a full file: the quick profile, byte
for byte (the committed state), or a profile merged onto it by ``pearl profile <name>``.

Merge rule (:func:`merge_params`): a mapping that is a config section (a pydantic model of
``pipeline/config.py``, e.g. ``pt`` or ``target.pebble``) merges key by key, recursively. Every
other value is replaced whole: scalars, lists, and maps keyed by names (``runs``, ``ipl_runs``,
``columns``, ``target.pebble.budgets``, ``labels.num_labels_by_target``, ``robomimic.horizons``,
``robomimic.hdf5_paths``). So a delta's ``runs:`` is the whole set of runs, never quick's runs
plus the delta's, and a delta cannot delete a key (every key is required anyway).
"""

from __future__ import annotations

import copy
import os
import shutil
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel

from pipeline.config import Config, ConfigError, load_params, parse_config

PROFILES_DIR = Path("profiles")
BASE_PROFILE = "quick"
REPLACED_WHOLE = frozenset({"runs", "ipl_runs", "columns", "ipl_columns"})  # name-keyed maps, even if a section one day


def _section(model: type[BaseModel] | None, key: str) -> type[BaseModel] | None:
    """The section model that ``key`` holds inside ``model``, or None for a value replaced whole."""
    field = model.model_fields.get(key) if model else None
    annotation = getattr(field, "annotation", None)
    if key in REPLACED_WHOLE or not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
        return None
    return annotation


def merge_params(base: dict[str, Any], delta: dict[str, Any], section: type[BaseModel] = Config) -> dict[str, Any]:
    """``base`` with ``delta`` deep-merged in by the module's rule; neither input is modified."""
    merged = copy.deepcopy(base)
    for key, value in delta.items():
        sub = _section(section, key)
        if sub is not None and isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = merge_params(merged[key], value, sub)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def profile_path(name: str, profiles_dir: Path = PROFILES_DIR) -> Path:
    path = Path(profiles_dir) / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in Path(profiles_dir).glob("*.yaml"))
        raise ConfigError(f"no profile {name!r} in {profiles_dir}/; known: {known}")
    return path


def profile_params(name: str, profiles_dir: Path = PROFILES_DIR) -> dict[str, Any]:
    """The full params of a profile: the base profile, or the base with the profile's delta merged in."""
    base = load_params(profile_path(BASE_PROFILE, profiles_dir))
    if name == BASE_PROFILE:
        return base
    delta = load_params(profile_path(name, profiles_dir))
    if not isinstance(delta, dict):
        raise ConfigError(f"{profiles_dir}/{name}.yaml: expected a mapping of the keys that differ from {BASE_PROFILE}")
    merged = merge_params(base, delta)
    if merged.get("profile") != name:
        raise ConfigError(f"{profiles_dir}/{name}.yaml: profile = {merged.get('profile')!r}, expected {name!r}")
    return merged


def _header(name: str, profiles_dir: Path) -> str:
    return (f"# Written by `pearl profile {name}`: {profiles_dir}/{BASE_PROFILE}.yaml deep-merged with "
            f"{profiles_dir}/{name}.yaml\n# (merge rule: pipeline/profiles.py). Edit those files, not this one; "
            f"`pearl profile {BASE_PROFILE}`\n# switches back. Key meanings: the comments of "
            f"{profiles_dir}/{BASE_PROFILE}.yaml and pipeline/config.py.\n")


def write_profile(name: str, params: Path, profiles_dir: Path = PROFILES_DIR) -> Config:
    """Validate profile ``name`` and write it to ``params`` (whole, through a temporary sibling).

    The base profile is copied byte for byte, comments included, so switching back restores the
    committed params.yaml exactly; a merged profile is written as plain YAML under a header.
    """
    data = profile_params(name, profiles_dir)
    cfg = parse_config(data, origin=f"profile {name} ({profiles_dir}/{name}.yaml)")
    params = Path(params)
    tmp = params.with_name(f".{params.name}.tmp")
    if name == BASE_PROFILE:
        shutil.copyfile(profile_path(name, profiles_dir), tmp)
    else:
        body = yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=4096, allow_unicode=True)
        tmp.write_text(_header(name, profiles_dir) + body)
    os.replace(tmp, params)
    return cfg
