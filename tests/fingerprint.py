"""Fingerprints of a DAG run's outputs, to check that a refactor changes no result (issue 16).

A fingerprint holds, per zarr array under data/, its dtype, shape and float64 sum, absolute sum and
sum of squares, and every number of the metrics JSON under reports/{eval,labels,rewards}. Two runs
match when those agree to 1e-6 relative. Collection and labels (MuJoCo, numpy) are compared on any
machine; the torch-trained outputs (rewards, policies, evaluation) only on the platform that
recorded them (same torch build, CPU model and vector extensions), since another CPU may round a
reduction differently and training amplifies it.
"""

from __future__ import annotations

import json
import math
import platform
from pathlib import Path

import numpy as np

TORCH_TRAINED = ("data/rewards/", "data/policies/", "reports/eval/", "reports/rewards/")


def platform_key() -> str:
    import torch

    info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").is_file() else ""
    model = next((line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")), platform.processor())
    flags = next((line.split(":", 1)[1].split() for line in info.splitlines() if line.startswith("flags")), [])
    vector = sorted(f for f in flags if f.startswith(("avx", "amx", "fma")))
    return f"torch {torch.__version__} | {model} | {' '.join(vector)}"


def _numbers(value, prefix: str, out: dict) -> None:
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return
    if isinstance(value, (int, float)):
        out[prefix] = float(value)
    elif isinstance(value, dict):
        for key, item in value.items():
            if key != "params":  # the params block is checked by the configs' own tests
                _numbers(item, f"{prefix}.{key}", out)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _numbers(item, f"{prefix}[{i}]", out)


def fingerprint(repo: Path) -> dict[str, dict]:
    import zarr

    prints: dict[str, dict] = {}
    for store in sorted((repo / "data").rglob("*.zarr")):
        group = zarr.open_group(str(store), mode="r")
        for name, array in sorted(group.arrays()):
            values = np.asarray(array[...], dtype=np.float64)
            prints[f"{store.relative_to(repo)}/{name}"] = {
                "dtype": str(array.dtype), "shape": list(array.shape),
                "sum": float(values.sum()), "abs": float(np.abs(values).sum()), "sq": float(np.square(values).sum())}
    for folder in ("eval", "labels", "rewards"):
        for path in sorted((repo / "reports" / folder).glob("*.json")):
            numbers: dict[str, float] = {}
            _numbers(json.loads(path.read_text()), "", numbers)
            prints[str(path.relative_to(repo))] = numbers
    return prints


def differences(recorded: dict, measured: dict, compare_trained: bool) -> list[str]:
    """Keys that differ (missing, extra, or a number off by more than 1e-6 relative)."""
    problems = []
    for key in sorted(set(recorded) | set(measured)):
        if key.startswith(TORCH_TRAINED) and not compare_trained:
            continue
        old, new = recorded.get(key), measured.get(key)
        if old is None or new is None:
            problems.append(f"{key}: {'missing' if new is None else 'new'}")
            continue
        for field in sorted(set(old) | set(new)):
            a, b = old.get(field), new.get(field)
            same = a == b if not isinstance(a, float) or not isinstance(b, float) else math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9)
            if not same:
                problems.append(f"{key} {field}: recorded {a}, now {b}")
    return problems
