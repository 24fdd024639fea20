"""Evaluation with its environments in 1 vs N processes (``eval.workers``), in one process, rounds
alternating: env steps/s of stepping alone (``EnvPool.step_many``, zero actions) and of whole
evaluations (``evaluate_policies`` with a batched MLP policy of IQL's actor shape, 5 seeds, 1 torch
thread), and the ratio of each. Checks that both widths give identical results. Writes
reports/benchmarks/eval_workers.json.

    .venv/bin/python benchmarks/eval_workers.py [--task window-open] [--workers 2] [--rounds 3]
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import typer

from pipeline.config import load_config
from pipeline.evaluate import EnvPool, evaluate_policies, torch_policy
from pipeline.rl.nets import EnsembleMLP, seed_generators

OUT = Path("reports/benchmarks/eval_workers.json")
SEEDS, EPISODES, STEP_ROUNDS = 5, 4, 300


def mlp_policy(obs_dim: int, action_dim: int, hidden: list[int]):
    """Untrained actors of IQL's shape: the same forward-pass cost as a trained policy's."""
    actor = EnsembleMLP(SEEDS, 1, obs_dim, hidden, action_dim)
    actor.initialise(seed_generators(list(range(SEEDS)), 0))
    return torch_policy(lambda obs: torch.tanh(actor(obs)), "cpu")


def stepping_rate(pool: EnvPool) -> float:
    """Env steps/s of ``step_many`` on every slot (episodes restarted as they end)."""
    pool.start_many({slot: slot for slot in range(pool.size)})
    zero = np.zeros(pool.action_dim, np.float32)
    start = time.perf_counter()
    for _ in range(STEP_ROUNDS):
        for slot, step in pool.step_many({slot: zero for slot in range(pool.size)}).items():
            if step.truncated:
                pool.start_many({slot: slot})
    return STEP_ROUNDS * pool.size / (time.perf_counter() - start)


def main(task: str = "window-open", workers: int = 2, rounds: int = 3) -> None:
    torch.set_num_threads(1)
    cfg = load_config(Path("profiles/quick.yaml"))
    size, length = cfg.eval.num_envs, cfg.eval.episode_length
    pools = {w: EnvPool(task, size, length, workers=w) for w in (1, workers)}
    policy = mlp_policy(pools[1].obs_dim, pools[1].action_dim, list(cfg.iql.hidden))
    stepping: dict[int, list[float]] = {1: [], workers: []}
    evaluation: dict[int, list[float]] = {1: [], workers: []}
    results = {}
    try:
        for _ in range(rounds):
            for w, pool in pools.items():
                stepping[w].append(stepping_rate(pool))
                start = time.perf_counter()
                results[w] = evaluate_policies(policy, SEEDS, EPISODES, pool, cfg.eval.env_seed)
                evaluation[w].append(results[w].steps.sum() / (time.perf_counter() - start))
    finally:
        for pool in pools.values():
            pool.close()
    identical = all(np.array_equal(getattr(results[1], f), getattr(results[workers], f)) for f in ("success", "steps", "returns"))
    med = lambda xs: statistics.median(xs)  # noqa: E731
    report = {
        "task": task, "num_envs": size, "workers": workers, "rounds": rounds, "seeds": SEEDS, "torch_threads": 1,
        "stepping_env_steps_per_s": {"1": med(stepping[1]), str(workers): med(stepping[workers])},
        "evaluation_env_steps_per_s": {"1": med(evaluation[1]), str(workers): med(evaluation[workers])},
        "stepping_speedup": med([b / a for a, b in zip(stepping[1], stepping[workers])]),
        "evaluation_speedup": med([b / a for a, b in zip(evaluation[1], evaluation[workers])]),
        "identical_results": identical,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))
    if not identical:
        raise SystemExit("the two pool widths gave different results")


if __name__ == "__main__":
    typer.run(main)
