"""The one reward-scaling rule of the offline RL data, shared by the reward stage's relabelling
(pipeline/reward/relabel.py) and ground-truth rewards (pipeline/rl/iql.py), and the policy stage's
optional per-step cap (``iql.reward_cap_quantile``); numpy only."""

from __future__ import annotations

import numpy as np


def return_range_scale(rewards: np.ndarray, episode_id: np.ndarray) -> float:
    """The one reward-scaling rule (PT's ``normalize`` for IQL on non-AntMaze tasks), for relabelled
    and ground-truth rewards alike: ``L / (R_max - R_min)``, L the longest episode, R the episodes'
    returns. Every episode returning the same is an error: no scale makes their differences 1."""
    _, episode_index, counts = np.unique(episode_id, return_inverse=True, return_counts=True)
    returns = np.bincount(episode_index.reshape(-1), weights=rewards.astype(np.float64))
    spread = returns.max() - returns.min()
    if spread <= 0:
        raise ValueError(f"all {len(returns)} episodes have the same return ({returns[0]:.6g}): the rewards cannot "
                         "be normalised by their return range")
    return float(counts.max() / spread)


def normalise(rewards: np.ndarray, episode_id: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """PT's IQL scaling per seed: rewards (S, N) -> (normalised (S, N), scale (S,))."""
    scale = np.array([return_range_scale(row, episode_id) for row in rewards], dtype=np.float64)
    return (rewards * scale[:, None]).astype(np.float32), scale.astype(np.float32)


def cap_at_quantile(rewards: np.ndarray, quantile: float) -> np.ndarray:
    """Each row of ``rewards`` (S, N) clipped from above at its own ``quantile`` of steps. A monotone,
    label-free transform: steps keep their order, but the few success-like steps with outsized
    rewards no longer dominate the returns. Measured on the quick pair at the median: it lifted the
    ground truth's IQL success from 66% to 98% but cut PT's learned rewards from 72% to 52%."""
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"iql.reward_cap_quantile must lie in (0, 1], got {quantile}")
    rewards = np.asarray(rewards, dtype=np.float32)
    caps = np.quantile(rewards, quantile, axis=-1, keepdims=True).astype(np.float32)
    return np.minimum(rewards, caps)
