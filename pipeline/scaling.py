"""The one reward-scaling rule of the offline RL data, shared by the reward stage's relabelling
(pipeline/reward/relabel.py) and ground-truth rewards (pipeline/rl/iql.py); numpy only."""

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
