"""Source preference datasets: M trajectories of length H (expert and random) labelled pairwise."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from pipeline.collect.rollout import expert_policy, uniform_random_action, run_episode
from pipeline.config import SourceConfig
from pipeline.envs import make_env
from pipeline.envs.metaworld import ENV_VERSION
from pipeline.labels.teacher import all_pairs, pair_labels


def collect_source(task: str, cfg: SourceConfig, seed: int) -> tuple[dict[str, np.ndarray], dict]:
    """Roll out ``M * expert_fraction`` expert and the rest uniform-random trajectories of length H
    and label every pair i < i' with the scripted teacher (1 = the second has the higher return)."""
    num_expert = int(round(cfg.num_trajectories * cfg.expert_fraction))
    env = make_env(task, seed, cfg.segment_length)  # the task's suite: Meta-World's or one built on it
    rng = np.random.default_rng(seed)
    expert = expert_policy(task)
    episodes = []
    for i in tqdm(range(cfg.num_trajectories), desc=f"source {task}", unit="traj"):
        episode = run_episode(env, expert if i < num_expert else uniform_random_action, rng, cfg.segment_length)
        episodes.append(episode)
    env.close()
    returns = np.array([e.rewards.sum() for e in episodes], dtype=np.float32)
    first, second = all_pairs(len(episodes))
    arrays = {
        "observations": np.stack([e.observations for e in episodes]),
        "actions": np.stack([e.actions for e in episodes]),
        "rewards": np.stack([e.rewards for e in episodes]),
        "success": np.stack([e.success for e in episodes]),
        "returns": returns,
        "is_expert": np.arange(len(episodes)) < num_expert,
        "first": first,
        "second": second,
        "label": pair_labels(returns[first], returns[second]),
    }
    attrs = {
        "task": task,
        "env": f"metaworld-{ENV_VERSION}-goal-hidden",
        "segment_length": cfg.segment_length,
        "obs_dim": env.obs_dim,
        "action_dim": env.action_dim,
        "seed": seed,
        "label_convention": "1 = second preferred, 0.5 = tie",
    }
    return arrays, attrs
