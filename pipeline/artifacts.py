"""zarr v3 artifacts exchanged between stages: write atomically, read with validation.

Every store is written into a temporary sibling and renamed into place only when complete
(:mod:`pipeline.atomic`), so a killed stage never leaves a half store behind and the previous
artifact stays readable. Torch checkpoints are read through :func:`read_checkpoint`. Arrays use
coarse chunks (a few per array) because DVC hashes every file of a directory output.

Schemas (``kind`` attribute):

* ``source``: ``observations (M, H, d)``, ``actions (M, H, a)``, ``rewards (M, H)``,
  ``returns (M,)``, ``is_expert (M,)``; pair labels ``first, second, label (P,)``.
* ``target``: offline dataset ``observations (N, d)``, ``actions (N, a)``, ``rewards (N,)``,
  ``success, terminals, timeouts (N,)``, ``episode_id (N,)``; candidate segments
  ``segment_start (K,)`` with ``segment_length`` in attrs.
  PEBBLE stores add its queried pairs ``query_first, query_second (Q,)`` (indices into
  ``segment_start``) and their scripted ``query_label (Q,)``.
* ``labels``: ``first, second (P,)`` (indices into the target's segments), ``label (P,)`` in
  {0, 0.5, 1}, ``raw_score (P,)``, ``oracle_label (P,)``.
  Optional: ``batch, cross_cluster (P,)``; CPA's kept ``plans (B, M, N)``, ``batch_segments (B, N)``
  and per solved problem ``problem_{iterations,converged,marginal_error,valid} (S,)``.
* ``rewards``: relabelled target rewards per seed ``raw, normalised (S, N)``, ``scale, seeds (S,)``.

Label convention everywhere (the paper's): 1 means the *second* segment is preferred.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import zarr

from pipeline.atomic import atomic_dir

SCHEMA_VERSION = 1
CHUNK_BYTES = 64 * 2**20  # one chunk file per 64 MiB: a store has a handful of files


class ArtifactError(RuntimeError):
    """A store is missing, truncated, corrupt or does not match its schema."""


@dataclass(frozen=True)
class ArraySpec:
    ndim: int
    dtype_kind: str  # numpy dtype kinds allowed: "f" float, "i" int, "b" bool, "u" unsigned
    axis0: str  # name of the leading dimension, arrays sharing it must agree in length
    values: tuple[float, ...] = ()  # the only values allowed (empty: any finite value)


@dataclass(frozen=True)
class Schema:
    kind: str
    arrays: Mapping[str, ArraySpec]
    required_attrs: tuple[str, ...] = ()
    optional_arrays: Mapping[str, ArraySpec] = field(default_factory=dict)
    widths: Mapping[str, str] = field(default_factory=dict)  # array -> the attribute its last dim must equal


LABEL_VALUES = (0.0, 0.5, 1.0)  # 1 = second preferred, 0.5 = tie
_WIDTHS = {"observations": "obs_dim", "actions": "action_dim"}
_PAIRS = {
    "first": ArraySpec(1, "i", "P"),
    "second": ArraySpec(1, "i", "P"),
    "label": ArraySpec(1, "f", "P", LABEL_VALUES),
}

SCHEMAS: dict[str, Schema] = {
    "source": Schema(
        kind="source",
        arrays={
            "observations": ArraySpec(3, "f", "M"),
            "actions": ArraySpec(3, "f", "M"),
            "rewards": ArraySpec(2, "f", "M"),
            "returns": ArraySpec(1, "f", "M"),
            "is_expert": ArraySpec(1, "b", "M"),
            "success": ArraySpec(2, "b", "M"),
            **_PAIRS,
        },
        required_attrs=("task", "segment_length", "obs_dim", "action_dim"),
        widths=_WIDTHS,
    ),
    "target": Schema(
        kind="target",
        arrays={
            "observations": ArraySpec(2, "f", "N"),
            "actions": ArraySpec(2, "f", "N"),
            "rewards": ArraySpec(1, "f", "N"),
            "success": ArraySpec(1, "b", "N"),
            "terminals": ArraySpec(1, "b", "N"),
            "timeouts": ArraySpec(1, "b", "N"),
            "episode_id": ArraySpec(1, "i", "N"),
            "segment_start": ArraySpec(1, "i", "K"),
        },
        required_attrs=("task", "segment_length", "obs_dim", "action_dim", "collector"),
        optional_arrays={
            "quality_level": ArraySpec(1, "i", "N"),
            # Robomimic (pipeline/collect/robomimic_hdf5.py): operator, sparse task and shaped rewards
            "operator_id": ArraySpec(1, "i", "N"),
            "env_rewards": ArraySpec(1, "f", "N"),
            "dense_rewards": ArraySpec(1, "f", "N"),
            # PEBBLE's feedback buffer: pair p = (segment_start[query_first[p]], ...[query_second[p]])
            "query_first": ArraySpec(1, "i", "Q"),
            "query_second": ArraySpec(1, "i", "Q"),
            "query_label": ArraySpec(1, "f", "Q", LABEL_VALUES),
        },
        widths=_WIDTHS,
    ),
    "labels": Schema(
        kind="labels",
        arrays={**_PAIRS, "raw_score": ArraySpec(1, "f", "P"), "oracle_label": ArraySpec(1, "f", "P", LABEL_VALUES)},
        required_attrs=("method", "source_task", "target_task"),
        optional_arrays={  # pipeline/labels: provenance of every pair and the CPA solver's diagnostics
            "batch": ArraySpec(1, "i", "P"), "cross_cluster": ArraySpec(1, "b", "P"),
            "normalised_score": ArraySpec(1, "f", "P"), "is_oracle": ArraySpec(1, "b", "P"),
            "flipped": ArraySpec(1, "b", "P"),
            "plans": ArraySpec(3, "f", "B"), "batch_segments": ArraySpec(2, "i", "B"),
            "problem_iterations": ArraySpec(1, "i", "S"), "problem_converged": ArraySpec(1, "b", "S"),
            "problem_marginal_error": ArraySpec(1, "f", "S"), "problem_valid": ArraySpec(1, "b", "S"),
        },
    ),
    # reward@<run>: relabelled rewards of the target's offline dataset, one row per seed
    "rewards": Schema(
        kind="rewards",
        arrays={
            "raw": ArraySpec(2, "f", "S"),
            "normalised": ArraySpec(2, "f", "S"),
            "scale": ArraySpec(1, "f", "S"),
            "seeds": ArraySpec(1, "i", "S"),
        },
        required_attrs=("model", "target_task", "labels", "segment_length"),
    ),
}


@dataclass
class Store:
    """A validated artifact loaded into memory."""

    path: Path
    kind: str
    arrays: dict[str, np.ndarray]
    attrs: dict[str, Any]

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.arrays[name]
        except KeyError:
            raise ArtifactError(f"{self.path}: no array {name!r} (has: {sorted(self.arrays)})") from None


def _chunks(array: np.ndarray) -> tuple[int, ...]:
    row_bytes = max(1, array[0].nbytes) if array.shape and array.shape[0] else 1
    rows = max(1, min(array.shape[0] if array.shape else 1, CHUNK_BYTES // row_bytes))
    return (rows, *array.shape[1:]) if array.shape else ()


def _jsonable(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """Attributes must round-trip through JSON exactly; fail loudly before writing if not."""
    try:
        return json.loads(json.dumps(attrs, default=_json_default))
    except (TypeError, ValueError) as err:
        raise ArtifactError(f"attributes are not JSON-serialisable: {err}") from None


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"cannot store {type(value).__name__} in attributes")


def validate(kind: str, arrays: Mapping[str, np.ndarray], origin: str, attrs: Mapping[str, Any] | None = None) -> None:
    """Check names, ranks, dtypes, allowed values and shared leading lengths against the schema of
    ``kind``; with ``attrs``, also widths against ``obs_dim`` / ``action_dim`` and the segments."""
    schema = SCHEMAS.get(kind)
    if schema is None:
        raise ArtifactError(f"{origin}: unknown artifact kind {kind!r} (known: {sorted(SCHEMAS)})")
    lengths: dict[str, tuple[str, int]] = {}
    specs = {**schema.arrays, **{k: v for k, v in schema.optional_arrays.items() if k in arrays}}
    for name, spec in specs.items():
        if name not in arrays:
            raise ArtifactError(f"{origin}: missing array {name!r} required by the {kind} schema")
        array = arrays[name]
        if array.ndim != spec.ndim:
            raise ArtifactError(f"{origin}: array {name!r} has {array.ndim} dims, the {kind} schema wants {spec.ndim}")
        if array.dtype.kind not in spec.dtype_kind:
            raise ArtifactError(f"{origin}: array {name!r} has dtype {array.dtype}, the {kind} schema wants kind {spec.dtype_kind!r}")
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            raise ArtifactError(f"{origin}: array {name!r} contains NaN or inf")
        if spec.values and not np.isin(array, spec.values).all():
            bad = array[~np.isin(array, spec.values)]
            raise ArtifactError(f"{origin}: array {name!r} holds {bad[0]!r} ({len(bad)} entries outside {list(spec.values)})")
        seen = lengths.setdefault(spec.axis0, (name, array.shape[0]))
        if seen[1] != array.shape[0]:
            raise ArtifactError(
                f"{origin}: array {name!r} has {array.shape[0]} rows but {seen[0]!r} has {seen[1]} "
                f"(both index axis {spec.axis0})"
            )
    if attrs is not None:
        _check_widths(schema, arrays, attrs, origin)
        if kind == "target" and "segment_length" in attrs:
            _check_segments(arrays, int(attrs["segment_length"]), origin)


def _check_widths(schema: Schema, arrays: Mapping[str, np.ndarray], attrs: Mapping[str, Any], origin: str) -> None:
    for name, attr in schema.widths.items():
        if name in arrays and attr in attrs and arrays[name].shape[-1] != int(attrs[attr]):
            raise ArtifactError(f"{origin}: array {name!r} is {arrays[name].shape[-1]} wide but attribute "
                                f"{attr} = {attrs[attr]}")


def _check_segments(arrays: Mapping[str, np.ndarray], length: int, origin: str) -> None:
    """Every candidate segment lies inside the dataset and inside one episode; query pairs index them."""
    starts, episode = arrays["segment_start"].astype(np.int64), arrays["episode_id"]
    if len(starts) and starts.min() < 0:
        raise ArtifactError(f"{origin}: segment_start holds {int(starts.min())}; starts index transitions from 0")
    ends = starts + length - 1
    if len(starts) and ends.max() >= len(episode):
        raise ArtifactError(f"{origin}: segment_start {int(starts[ends.argmax()])} + segment_length {length} runs past "
                            f"the {len(episode)} transitions")
    crossing = np.flatnonzero(episode[starts] != episode[ends])
    if len(crossing):
        s = int(starts[crossing[0]])
        raise ArtifactError(f"{origin}: {len(crossing)} of {len(starts)} segments cross an episode boundary (segment_start {s}: "
                            f"episode {int(episode[s])} to {int(episode[s + length - 1])}, segment_length {length})")
    for name in ("query_first", "query_second"):
        if name in arrays and len(arrays[name]) and not (0 <= arrays[name].min() and arrays[name].max() < len(starts)):
            raise ArtifactError(f"{origin}: array {name!r} indexes outside the {len(starts)} segments")


def segment_steps(target: "Store") -> np.ndarray:
    """Transition indices ``(K, H)`` of a target store's candidate segments, ``segment_start + [0, H)``:
    the one place segments are cut (labels, reward training; read_store has checked that each lies
    inside one episode)."""
    length = int(target.attrs["segment_length"])
    return target["segment_start"][:, None] + np.arange(length)[None, :]


def target_fingerprint(target: "Store") -> str:
    """A content hash of what label sets index and read: segments, episodes, observations, actions, rewards."""
    digest = hashlib.sha256()
    for name in ("segment_start", "episode_id", "observations", "actions", "rewards"):
        array = np.ascontiguousarray(target[name])
        digest.update(f"{name}:{array.dtype.str}:{array.shape};".encode())
        digest.update(array.data)
    return digest.hexdigest()[:16]


def check_env_dims(store: "Store", env) -> None:
    """A dataset trains a policy that acts in ``env``: their observation and action sizes must agree."""
    have, want = (int(store.attrs["obs_dim"]), int(store.attrs["action_dim"])), (env.obs_dim, env.action_dim)
    if have != want:
        raise ArtifactError(f"{store.path}: obs_dim, action_dim = {have}, but the {store.attrs['task']} environment "
                            f"has {want}")


def check_labels_match_target(labels: "Store", target: "Store") -> None:
    """Label sets index their target store's segments: refuse one made from another store."""
    recorded, actual = labels.attrs.get("target_fingerprint"), target_fingerprint(target)
    if recorded is None:
        raise ArtifactError(f"{labels.path}: no target_fingerprint attribute (written by an older `pearl labels`?); "
                            "rerun the labels stage")
    if recorded != actual:
        raise ArtifactError(f"{labels.path} was made from another target store than {target.path} (target_fingerprint "
                            f"{recorded} vs {actual}); rerun `pearl labels` on this target store")


def write_store(path: Path | str, kind: str, arrays: Mapping[str, np.ndarray], attrs: Mapping[str, Any]) -> Path:
    """Validate and write a store atomically: temporary sibling first, swapped in when complete."""
    path = Path(path)
    arrays = {name: np.ascontiguousarray(a) for name, a in arrays.items()}
    validate(kind, arrays, origin=str(path), attrs=attrs)
    meta = _jsonable({**attrs, "kind": kind, "schema_version": SCHEMA_VERSION, "arrays": sorted(arrays)})
    with atomic_dir(path) as tmp:  # pipeline.atomic: built beside, swapped in whole
        group = zarr.open_group(zarr.storage.LocalStore(str(tmp)), mode="w", zarr_format=3)
        for name, array in arrays.items():
            dest = group.create_array(name=name, shape=array.shape, dtype=array.dtype, chunks=_chunks(array),
                config={"write_empty_chunks": True},  # every chunk on disk: a missing one means damage
            )
            dest[...] = array
        group.update_attributes(meta)  # written last: a store without it is incomplete
    return path


def read_store(path: Path | str, kind: str) -> Store:
    """Open, load and validate a store; every failure names the store and the field."""
    path = Path(path)
    if not (path / "zarr.json").is_file():
        raise ArtifactError(f"{path}: not a zarr store (missing zarr.json); was the stage that writes it run?")
    try:
        group = zarr.open_group(zarr.storage.LocalStore(str(path), read_only=True), mode="r", zarr_format=3)
        attrs = dict(group.attrs)
    except Exception as err:  # zarr raises many types for a damaged store
        raise ArtifactError(f"{path}: cannot open store: {err}") from None
    if attrs.get("kind") != kind:
        raise ArtifactError(f"{path}: store kind is {attrs.get('kind')!r}, expected {kind!r} (incomplete or wrong store?)")
    if attrs.get("schema_version") != SCHEMA_VERSION:
        raise ArtifactError(f"{path}: schema_version {attrs.get('schema_version')!r}, this code reads {SCHEMA_VERSION}")
    missing = [a for a in SCHEMAS[kind].required_attrs if a not in attrs]
    if missing:
        raise ArtifactError(f"{path}: missing attributes {missing} required by the {kind} schema")
    arrays = {name: _load_array(group, path, name) for name in attrs.get("arrays", [])}
    validate(kind, arrays, origin=str(path), attrs=attrs)
    return Store(path=path, kind=kind, arrays=arrays, attrs=attrs)


def read_checkpoint(path: Path | str, device: str = "cpu", keys: tuple[str, ...] = ()) -> dict:
    """Load a torch checkpoint dict; a missing, truncated or foreign file, or one without ``keys``,
    is one :class:`ArtifactError` naming the file (torch raises zip, pickle or EOF errors)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise ArtifactError(f"{path}: no checkpoint file; was the stage that writes it run?")
    try:
        blob = torch.load(path, map_location=device, weights_only=True)
    except Exception as err:  # EOFError for 0 bytes, RuntimeError for a cut zip, UnpicklingError...
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ArtifactError(f"{path}: unreadable checkpoint ({path.stat().st_size} bytes; truncated or "
                            f"corrupt? {reason}); rerun the stage that writes it") from None
    missing = [k for k in keys if not isinstance(blob, dict) or k not in blob]
    if missing:
        raise ArtifactError(f"{path}: checkpoint lacks {missing} (not written by this pipeline?)")
    return blob


def _load_array(group: zarr.Group, path: Path, name: str) -> np.ndarray:
    try:
        node = group[name]
    except KeyError:
        raise ArtifactError(f"{path}: array {name!r} is listed in the attributes but missing") from None
    try:
        data = node[...]
    except Exception as err:
        raise ArtifactError(f"{path}: array {name!r} is unreadable (truncated or corrupt chunk?): {err}") from None
    # a deleted chunk file silently reads as the fill value; count the chunk files to catch it
    expected = int(np.prod(node.cdata_shape)) if node.size else 0
    present = sum(1 for _ in (path / name / "c").rglob("*") if _.is_file()) if expected else 0
    if present != expected:
        raise ArtifactError(f"{path}: array {name!r} has {present} of {expected} chunk files (truncated store)")
    return np.asarray(data)

