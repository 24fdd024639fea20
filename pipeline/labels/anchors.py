"""Label-free anchors: uniform-random rollouts of the target env, and the prior they give.

Segments of a uniform random policy need no label: whatever the task, they are (nearly) the worst
behaviour it has. Two label methods use them:

* ``random_prior`` (no source task at all): a target segment's score is how far its states lie from
  the random rollouts' states (mean over its steps of the distance to the k-th nearest random
  state). Pairs are labelled by score: "further from random is better". It is the baseline that
  shows what cross-task transfer adds beyond "random is worst".
* ``cpa_rank`` ties these anchors to the source's least-preferred segments inside each GW problem
  (see :mod:`pipeline.labels.rank`).

The rollouts use their own seed stream (``seed + ANCHOR_SEED_OFFSET``), never the data's.
"""

from __future__ import annotations

import functools

import numpy as np

from pipeline.labels.pairs import LabelingError, Segments

ANCHOR_SEED_OFFSET = 7919


@functools.lru_cache(maxsize=8)  # deterministic; the harness asks for the same rollouts per method
def random_rollouts(task: str, episodes: int, episode_length: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``episodes`` uniform-random episodes of the target env: observations and actions (E, T, d|a)."""
    from pipeline.collect.rollout import uniform_random_action, run_episode
    from pipeline.envs import make_env

    env = make_env(task, seed + ANCHOR_SEED_OFFSET, episode_length)
    rng = np.random.default_rng(seed + ANCHOR_SEED_OFFSET)
    runs = [run_episode(env, uniform_random_action, rng, episode_length) for _ in range(episodes)]
    env.close()
    length = min(len(r) for r in runs)
    return (np.stack([r.observations[:length] for r in runs]), np.stack([r.actions[:length] for r in runs]))


def anchor_segments(observations: np.ndarray, actions: np.ndarray, length: int, count: int, seed: int) -> Segments:
    """``count`` random windows of ``length`` steps from the rollouts (E, T, .), returns zero (unknown)."""
    episodes, steps = observations.shape[:2]
    if steps < length:
        raise LabelingError(f"random rollouts of {steps} steps are shorter than the segment length {length} "
                            "(labels.<method>.rollout_length)")
    rng = np.random.default_rng(seed + ANCHOR_SEED_OFFSET + 1)
    episode = rng.integers(episodes, size=count)
    start = rng.integers(0, steps - length + 1, size=count)
    window = start[:, None] + np.arange(length)[None, :]
    return Segments(observations[episode[:, None], window], actions[episode[:, None], window], np.zeros(count))


def novelty_scores(segment_obs: np.ndarray, reference_obs: np.ndarray, k: int, chunk: int = 4096) -> np.ndarray:
    """Per segment (K, H, d): mean over its steps of the distance to the k-th nearest reference state."""
    flat = segment_obs.reshape(-1, segment_obs.shape[-1]).astype(np.float64)
    reference = reference_obs.reshape(-1, reference_obs.shape[-1]).astype(np.float64)
    if len(reference) < k:
        raise LabelingError(f"{len(reference)} reference states cannot give a {k}-th nearest neighbour "
                            "(labels.<method>.knn_k; more anchor_episodes or a smaller state_stride)")
    ref_sq = (reference**2).sum(axis=1)
    kth = np.empty(len(flat))
    for begin in range(0, len(flat), chunk):
        part = flat[begin : begin + chunk]
        sq = (part**2).sum(axis=1)[:, None] + ref_sq[None, :] - 2.0 * part @ reference.T
        kth[begin : begin + chunk] = np.sqrt(np.partition(np.maximum(sq, 0.0), k - 1, axis=1)[:, k - 1])
    return kth.reshape(segment_obs.shape[0], -1).mean(axis=1)


def labels_from_scores(score: np.ndarray, first: np.ndarray, second: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """1 where the second segment scores higher by more than ``margin``, 0 where lower, 0.5 within it."""
    diff = score[second] - score[first]
    return np.where(diff > margin, 1.0, np.where(diff < -margin, 0.0, 0.5)).astype(np.float32)
