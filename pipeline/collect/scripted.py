"""Scripted mixed-quality target datasets (the IPL paper's Meta-World recipe) and their segments.

Quality levels are the scripted expert with a probability ``p`` per step of switching to a uniform
random action held for ``random_hold`` steps, plus episodes of a uniform random policy. Returns
and success fall with ``p`` (measured per level and stored in the attributes).
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from pipeline.collect.rollout import Episode, corrupted_expert, episode_success, uniform_random_action, run_episode
from pipeline.config import ConfigError, TargetConfig
from pipeline.envs import make_env
from pipeline.envs.metaworld import ENV_VERSION

RANDOM_LEVEL = -1  # quality_level of uniform-random episodes


def _plan(cfg: TargetConfig) -> list[int]:
    """Quality level index of every episode, in collection order."""
    s = cfg.scripted
    return [lvl for lvl in range(len(s.random_action_probs)) for _ in range(s.episodes_per_level)] + [
        RANDOM_LEVEL
    ] * s.random_episodes


def collect_scripted(task: str, cfg: TargetConfig, seed: int) -> tuple[dict[str, np.ndarray], dict]:
    s = cfg.scripted
    env = make_env(task, seed, cfg.episode_length)  # the task's suite: Meta-World's or one built on it
    rng = np.random.default_rng(seed)
    episodes: list[Episode] = []
    plan = _plan(cfg)
    bar = tqdm(plan, desc=f"target {task} (scripted)", unit="ep")
    for level in bar:
        if level == RANDOM_LEVEL:
            policy = uniform_random_action
        else:
            policy = corrupted_expert(task, s.random_action_probs[level], s.random_hold, s.action_noise_std)
        episodes.append(run_episode(env, policy, rng, cfg.episode_length))
    env.close()
    arrays = episodes_to_arrays(episodes, np.array(plan, dtype=np.int64))
    arrays["segment_start"] = sample_segments(arrays["episode_id"], cfg.segment_length, cfg.num_segments, rng)
    attrs = {
        "task": task,
        "env": f"metaworld-{ENV_VERSION}-goal-hidden",
        "collector": "scripted",
        "segment_length": cfg.segment_length,
        "obs_dim": env.obs_dim,
        "action_dim": env.action_dim,
        "seed": seed,
        "num_episodes": len(episodes),
        "levels": level_summary(episodes, plan, s.random_action_probs),
    }
    return arrays, attrs


def level_summary(episodes: list[Episode], plan: list[int], probs: tuple[float, ...]) -> list[dict]:
    """Success rate and mean return of every quality level, for the store's attributes."""
    summary = []
    for level in sorted(set(plan), key=lambda lvl: (lvl == RANDOM_LEVEL, lvl)):
        mine = [e for e, lvl in zip(episodes, plan) if lvl == level]
        summary.append(
            {
                "level": level,
                "policy": "random" if level == RANDOM_LEVEL else f"expert, random_action_prob={probs[level]}",
                "episodes": len(mine),
                "success_rate": float(np.mean([episode_success(e) for e in mine])),
                "mean_return": float(np.mean([e.rewards.sum() for e in mine])),
            }
        )
    return summary


def episodes_to_arrays(episodes: list[Episode], levels: np.ndarray) -> dict[str, np.ndarray]:
    """Flatten episodes into the offline-dataset arrays of the target schema."""
    lengths = np.array([len(e) for e in episodes])
    ends = np.cumsum(lengths) - 1
    terminals = np.zeros(lengths.sum(), dtype=bool)  # Meta-World never terminates early
    timeouts = np.zeros(lengths.sum(), dtype=bool)
    timeouts[ends[[e.truncated for e in episodes]]] = True
    return {
        "observations": np.concatenate([e.observations for e in episodes]),
        "actions": np.concatenate([e.actions for e in episodes]),
        "rewards": np.concatenate([e.rewards for e in episodes]),
        "success": np.concatenate([e.success for e in episodes]),
        "terminals": terminals,
        "timeouts": timeouts,
        "episode_id": np.repeat(np.arange(len(episodes), dtype=np.int64), lengths),
        "quality_level": np.repeat(levels, lengths),
    }


def sample_segments(episode_id: np.ndarray, length: int, count: int, rng: np.random.Generator,
                    key: str = "target.num_segments") -> np.ndarray:
    """Start indices of ``count`` distinct segments of ``length`` steps inside one episode, drawn
    uniformly; ``key`` names the param that asked for ``count``."""
    starts = valid_segment_starts(episode_id, length)
    if count > len(starts):  # never repeat a window: a repeated segment is a pair of twins
        raise ConfigError(f"{key} = {count} exceeds the {len(starts)} distinct {length}-step windows inside the "
                          "dataset's episodes; lower it or collect more data")
    return np.sort(rng.choice(starts, size=count, replace=False))


def valid_segment_starts(episode_id: np.ndarray, length: int) -> np.ndarray:
    """Every index whose next ``length`` steps stay in the same episode."""
    n = len(episode_id)
    if n < length:
        return np.array([], dtype=np.int64)
    candidates = np.arange(n - length + 1)
    same = episode_id[candidates] == episode_id[candidates + length - 1]
    return candidates[same].astype(np.int64)
