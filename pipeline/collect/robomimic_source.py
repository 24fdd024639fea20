"""Robomimic source preference dataset (paper App. C.2): from the task's MH data, the best
``source_best`` trajectories by the scripted teacher plus ``source_random`` uniform-random-policy
trajectories, all ``segment_length`` (100) steps, labelled pairwise by the same teacher.

A demonstration is usually longer than 100 steps; its trajectory is its best-scoring 100-step
window under the teacher (``robomimic.oracle``), and the best demos are those with the best window.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.collect.robomimic_hdf5 import (FileDemo, RobomimicFileError, dense_from_states, oracle_rewards,
                                             read_robomimic_hdf5)
from pipeline.envs.robomimic import OBS_KEYS, RobomimicEnv, base_task, robosuite_version
from pipeline.labels.teacher import all_pairs, pair_labels


def source_demos(task: str, cfg) -> tuple[list[FileDemo], str]:
    """The task's MH demos: a real file (collector robomimic_hdf5) or freshly generated ones."""
    rm = cfg.robomimic
    if rm.collector == "robomimic_hdf5":
        key = base_task(task)
        if key not in rm.hdf5_paths:
            raise RobomimicFileError(f"robomimic.hdf5_paths.{key} is not set (the source needs {task}'s low_dim.hdf5)")
        return read_robomimic_hdf5(Path(rm.hdf5_paths[key]), task, rm.filter_key)[0], rm.hdf5_paths[key]
    from pipeline.collect.robomimic_mh import generate_demos

    demos, _ = generate_demos(task, rm.demos_per_operator, rm.horizons[base_task(task)], cfg.seed, rm.linger, rm.levels)
    as_file = [FileDemo(f"demo_{i}", np.concatenate([d.obs[k][:-1] for k in OBS_KEYS], axis=1), d.actions,
                        d.rewards, np.r_[np.zeros(len(d) - 1, bool), d.success[-1]], d.states, d.level, d.operator)
               for i, d in enumerate(demos)]
    return as_file, "scripted_mh"


def best_windows(task: str, demos: list[FileDemo], oracle: str, length: int, count: int, seed: int) -> list[dict]:
    """The ``count`` demos with the highest-return ``length``-step window, best first."""
    dense = dense_from_states(task, demos, seed) if oracle != "sparse" else [(0.0, np.zeros(len(d.actions))) for d in demos]
    scored = []
    for i, (demo, (start, shaped)) in enumerate(zip(demos, dense)):
        if len(demo.actions) < length:
            continue
        rewards = oracle_rewards(oracle, demo.level, demo.rewards, shaped, start)
        sums = np.convolve(rewards, np.ones(length), mode="valid")
        t = int(np.argmax(sums))
        scored.append({"demo": i, "start": t, "return": float(sums[t]), "rewards": rewards[t:t + length],
                       "success": demo.rewards[t:t + length] > 0})
    if len(scored) < count:
        raise ValueError(f"{task}: only {len(scored)} demos have at least segment_length={length} steps, need {count}")
    scored.sort(key=lambda row: (-row["return"], row["demo"]))
    return scored[:count]


def random_trajectories(task: str, count: int, length: int, oracle: str, seed: int) -> list[dict]:
    """Uniform-random-policy rollouts of ``length`` steps with the teacher's rewards."""
    env = RobomimicEnv(task, seed=seed + 1, max_steps=length)
    rng = np.random.default_rng([seed, 1])
    out = []
    for _ in tqdm(range(count), desc=f"source {task} random", unit="traj"):
        obs = [env.reset()]
        start = float(env.env.reward(None))
        actions, sparse, dense, success = [], [], [], []
        for _ in range(length):
            action = rng.uniform(-1.0, 1.0, env.action_dim)
            step = env.step(action)
            obs.append(step.obs)
            actions.append(action)
            sparse.append(step.reward)
            dense.append(step.dense_reward)
            success.append(step.success)
        rewards = oracle_rewards(oracle, "random", np.array(sparse), np.array(dense), start)
        out.append({"observations": np.array(obs[:-1]), "actions": np.array(actions), "rewards": rewards,
                    "success": np.array(success)})
    env.close()
    return out


def collect_robomimic_source(task: str, cfg) -> tuple[dict[str, np.ndarray], dict]:
    """The source store's arrays and attributes for a Robomimic task (e.g. ``square-mh``)."""
    rm = cfg.robomimic
    H = rm.segment_length
    demos, origin = source_demos(task, cfg)
    best = best_windows(task, demos, rm.oracle, H, rm.source_best, cfg.seed)
    rand = random_trajectories(task, rm.source_random, H, rm.oracle, cfg.seed)
    observations = [demos[b["demo"]].obs[b["start"]:b["start"] + H] for b in best] + [r["observations"] for r in rand]
    actions = [demos[b["demo"]].actions[b["start"]:b["start"] + H] for b in best] + [r["actions"] for r in rand]
    rewards = np.stack([b["rewards"] for b in best] + [r["rewards"] for r in rand]).astype(np.float32)
    returns = rewards.sum(axis=1)
    first, second = all_pairs(len(returns))
    arrays = {
        "observations": np.stack(observations).astype(np.float32),
        "actions": np.clip(np.stack(actions), -1, 1).astype(np.float32),
        "rewards": rewards,
        "success": np.stack([b["success"] for b in best] + [r["success"] for r in rand]),
        "returns": returns,
        "is_expert": np.arange(len(returns)) < len(best),
        "first": first,
        "second": second,
        "label": pair_labels(returns[first], returns[second]),
    }
    attrs = {
        "task": task,
        "env": f"robosuite-{robosuite_version()}-{task}",
        "segment_length": H,
        "obs_dim": int(arrays["observations"].shape[2]),
        "action_dim": int(arrays["actions"].shape[2]),
        "seed": cfg.seed,
        "oracle": rm.oracle,
        "demos_from": origin,
        "num_demos": len(demos),
        "best": [{"demo": demos[b["demo"]].name, "operator": demos[b["demo"]].operator, "start": b["start"],
                  "return": b["return"]} for b in best],
        "label_convention": "1 = second preferred, 0.5 = tie",
    }
    return arrays, attrs
