"""Vectorised evaluation of a batch of deterministic policies (one per seed) on seeded environments.

Episode ``k`` of every seed runs on the environment reseeded with ``env_seed + k`` (common random
numbers across seeds and across runs), so the outcome of a (policy, episode) pair never depends on
which pooled environment plays it or how many play at once. ``num_envs`` environments step
together and one batched forward pass gives every seed's action for every live observation.
Success is the task's success flag at any step; by default an episode stops at its first success.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch
from tqdm import tqdm

from pipeline.atomic import atomic_write_text
from pipeline.config import EvalConfig
from pipeline.suites import suite_for

BatchPolicy = Callable[[np.ndarray], np.ndarray]  # observations (S, M, d) -> actions (S, M, a)


@dataclass
class EvalResult:
    success: np.ndarray  # (S, episodes) bool
    steps: np.ndarray  # (S, episodes) steps played (first success, else the episode length)
    returns: np.ndarray  # (S, episodes) task reward summed over the steps played

    @property
    def success_rate(self) -> np.ndarray:
        return self.success.mean(axis=1)

    def summary(self) -> dict:
        rates = self.success_rate
        return {
            "success": [float(r) for r in rates],
            "success_mean": float(rates.mean()),
            "success_std": float(rates.std()),  # population std over seeds, as the paper's tables
            "episodes_per_seed": int(self.success.shape[1]),
            "mean_steps": [float(s) for s in self.steps.mean(axis=1)],
            "mean_return": [float(r) for r in self.returns.mean(axis=1)],
        }


class EnvPool:
    """``size`` environments of one task (its suite's), built once (0.5 s each) and reused across
    evaluations; with ``workers`` > 1 they step in that many processes, this one included
    (pipeline/env_workers.py). ``envs``: the environments of this process, by slot."""

    def __init__(self, task: str, size: int, episode_length: int, workers: int = 1):
        self.task, self.size, self.episode_length = task, size, episode_length
        self.suite = suite_for(task)
        processes = max(1, min(workers, size))
        local = list(range(0, size, processes))  # process 0's share: this process
        self.envs = {slot: self.suite.make_env(task, slot, episode_length) for slot in local}
        self._workers = None
        if processes > 1:
            from pipeline.env_workers import WorkerEnvs

            self._workers = WorkerEnvs(task, [list(range(w, size, processes)) for w in range(1, processes)], episode_length)
        self.obs_dim, self.action_dim = self.envs[0].obs_dim, self.envs[0].action_dim

    @property
    def has_workers(self) -> bool:
        return self._workers is not None

    def start(self, slot: int, env_seed: int) -> np.ndarray:
        return self.start_many({slot: env_seed})[slot]

    def start_many(self, env_seeds: dict[int, int]) -> dict[int, np.ndarray]:
        """Start an episode in each slot: ``{slot: env seed}`` -> ``{slot: first observation}``."""
        def start_local(slot: int, env_seed: int) -> np.ndarray:
            # after reseeding, the episode depends on env_seed only, not on the slot or its history (tests)
            self.envs[slot].reseed(env_seed)
            return self.envs[slot].reset()

        return self._spread("start", env_seeds, start_local)

    def step_many(self, actions: dict[int, np.ndarray]) -> dict[int, object]:
        """One step in each slot: ``{slot: action}`` -> ``{slot: Step}``."""
        return self._spread("step", actions, lambda slot, action: self.envs[slot].step(action))

    def _spread(self, command: str, items: dict[int, object], local: Callable) -> dict[int, object]:
        """The workers' slots to them first, then this process's own, then the workers' answers."""
        if self._workers:
            self._workers.send(command, {slot: x for slot, x in items.items() if slot not in self.envs})
        answer = {slot: local(slot, x) for slot, x in items.items() if slot in self.envs}
        if self._workers:
            answer.update(self._workers.receive())
        return answer

    def close(self) -> None:
        if self._workers:
            self._workers.close()
        for env in self.envs.values():
            env.close()


def evaluate_policies(policy: BatchPolicy, num_seeds: int, episodes: int, pool: EnvPool, env_seed: int,
                      progress: bool = False, stop_on_success: bool = True) -> EvalResult:
    """Play ``episodes`` episodes for each of ``num_seeds`` policies on the pool's environments
    (``stop_on_success=False`` plays every episode to its end, for comparable returns)."""
    with one_torch_thread(pool.has_workers):
        return _evaluate(policy, num_seeds, episodes, pool, env_seed, progress, stop_on_success)


@contextmanager
def one_torch_thread(active: bool) -> Iterator[None]:
    """One torch thread while worker processes step the environments: the policy's forward pass is
    small, and a second OpenMP thread spinning after it takes the core a worker steps on (measured
    in the quick repro, same policies and results: each evaluation stage took 2.0-3.0x as long with
    2 torch threads as with 1)."""
    before = torch.get_num_threads()
    if active:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if active:
            torch.set_num_threads(before)


def _evaluate(policy: BatchPolicy, num_seeds: int, episodes: int, pool: EnvPool, env_seed: int, progress: bool,
              stop_on_success: bool) -> EvalResult:
    jobs = [(seed, k) for k in range(episodes) for seed in range(num_seeds)]
    success = np.zeros((num_seeds, episodes), dtype=bool)
    steps = np.zeros((num_seeds, episodes), dtype=np.int64)
    returns = np.zeros((num_seeds, episodes), dtype=np.float64)
    live: dict[int, tuple[int, int, int]] = {}  # slot -> (seed, episode, t)
    obs = np.zeros((pool.size, pool.obs_dim), dtype=np.float32)
    next_job = 0
    bar = tqdm(total=len(jobs), desc="evaluate", unit="ep", disable=not progress)
    while next_job < len(jobs) or live:
        starting = {}
        for slot in range(pool.size):
            if slot not in live and next_job < len(jobs):
                seed, k = jobs[next_job]
                starting[slot] = env_seed + k
                live[slot], next_job = (seed, k, 0), next_job + 1
        for slot, first in pool.start_many(starting).items():
            obs[slot] = first
        slots = sorted(live)
        actions = policy(np.broadcast_to(obs[slots], (num_seeds, len(slots), obs.shape[1])))
        stepped = pool.step_many({slot: actions[live[slot][0], i] for i, slot in enumerate(slots)})
        for slot in slots:
            seed, k, t = live[slot]
            step = stepped[slot]
            obs[slot], t = step.obs, t + 1
            returns[seed, k] += step.reward
            success[seed, k] |= step.success
            if (step.success and stop_on_success) or step.truncated or t >= pool.episode_length:
                steps[seed, k] = t
                del live[slot]
                bar.update()
            else:
                live[slot] = (seed, k, t)
    bar.close()
    return EvalResult(success, steps, returns)


def torch_policy(act: Callable[[torch.Tensor], torch.Tensor], device: str) -> BatchPolicy:
    """Wrap a batched torch actor ``(S, M, d) -> (S, M, a)`` for :func:`evaluate_policies`."""

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return act(torch.as_tensor(np.ascontiguousarray(obs), device=device)).cpu().numpy()

    return policy


def uniform_random_batch_policy(action_dim: int, seed: int) -> BatchPolicy:
    """Uniform random actions: the floor every learned policy must beat."""
    rng = np.random.default_rng(seed)
    return lambda obs: rng.uniform(-1.0, 1.0, (*obs.shape[:2], action_dim)).astype(np.float32)


def make_pool(task: str, cfg: EvalConfig, jobs: int) -> EnvPool:
    return EnvPool(task, min(cfg.num_envs, jobs), cfg.episode_length, cfg.workers)


def write_curve(curve: list[dict], seeds: list[int], tsv: Path) -> tuple[Path, Path]:
    """Learning curve for ``dvc plots``: TSV ``step, success_seed<s>..., success_mean`` and the
    same rows (plus losses) as JSON beside it, each written atomically."""
    header = ["step", *[f"success_seed{s}" for s in seeds], "success_mean"]
    lines = ["\t".join(header)]
    for row in curve:
        lines.append("\t".join([str(row["step"]), *[f"{x:.4f}" for x in row["success"]], f"{np.mean(row['success']):.4f}"]))
    atomic_write_text(tsv, "\n".join(lines) + "\n")
    rows = [{"step": r["step"], **{f"success_seed{s}": x for s, x in zip(seeds, r["success"])}, "success_mean": float(np.mean(r["success"])), **{f"{k}_mean": float(np.mean(v)) for k, v in r.items() if k not in ("step", "success")}} for r in curve]
    js = tsv.with_suffix(".json")
    atomic_write_text(js, json.dumps(rows, indent=1) + "\n")
    return tsv, js
