"""The scripted teacher: preferences from ground-truth returns (the oracle)."""

from __future__ import annotations

import numpy as np


def pair_labels(returns_first: np.ndarray, returns_second: np.ndarray) -> np.ndarray:
    """1 if the second segment has the higher return, 0 if lower, 0.5 on ties (paper convention)."""
    diff = np.asarray(returns_second, dtype=np.float64) - np.asarray(returns_first, dtype=np.float64)
    return np.where(diff > 0, 1.0, np.where(diff < 0, 0.0, 0.5)).astype(np.float32)


def all_pairs(count: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i, i') of every pair i < i' of ``count`` items."""
    first, second = np.triu_indices(count, k=1)
    return first.astype(np.int64), second.astype(np.int64)
