"""policy@<run> (and baselines@<target>): IQL on the target dataset with one run's rewards, all seeds
batched in one model (or several runs' on one store, as one model), with a learning curve from
periodic evaluation."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from pipeline import not_applicable
from pipeline.artifacts import ArtifactError, read_store
from pipeline.config import Config, IQLConfig, resolve_device, to_params
from pipeline.runners.policy_folder import save_run, train_with_curve, write_not_applicable
from pipeline.scaling import cap_at_quantile, normalise

REWARD_SOURCES = ("ground-truth", "constant")  # --rewards values that name no store


@dataclass(frozen=True)
class PolicyPaths:
    target: Path  # target store
    rewards: str  # a rewards store (data/rewards/<run>/rewards.zarr), ground-truth or constant
    out: Path  # policy folder (policy.pt, train.json); its name is the run's name
    curves: Path  # learning-curve TSV (JSON beside)
    seeds: tuple[int, ...] | None = None  # None: the rewards store's seeds, else params seed


def run(cfg: Config, paths: PolicyPaths) -> str:
    """Train IQL for every seed of one run at once and write the policy folder, the curve and the timings."""
    return run_batched(cfg, [paths])


def run_batched(cfg: Config, runs: Sequence[PolicyPaths]) -> str:
    """Train several runs on one target store as one model, run after run along the member axis,
    then write each run's folder, curve and timings as :func:`run` would. A member's initialisation,
    dropout and minibatches come from its seed alone, so each run trains as it would by itself (up
    to floating-point reassociation); what the runs share is each step's kernels and one set of
    curve rollouts, which is where batching pays on a GPU."""
    import torch

    from pipeline.malloc import retain_freed_memory
    from pipeline.rl.iql import BatchedIQL, offline_data, train_iql

    retain_freed_memory()  # each step re-allocates its activations: no mmap/munmap per step (pipeline/malloc.py)
    check_batchable(runs)
    messages, live = [], []
    for paths in runs:
        if paths.rewards not in REWARD_SOURCES and (reason := not_applicable.folder_reason(Path(paths.rewards).parent)):
            messages.append(write_not_applicable(paths.out, paths.curves, reason))
        else:
            live.append(paths)
    if not live:
        return "\n".join(messages)
    if cfg.iql.threads:
        torch.set_num_threads(cfg.iql.threads)
    device = resolve_device(cfg.device)
    store = read_store(live[0].target, "target")
    seeds = [list(p.seeds) if p.seeds is not None else default_seeds(p.rewards, cfg.seed) for p in live]
    resolved = [resolve_rewards(p.rewards, store.arrays, s, cfg.iql) for p, s in zip(live, seeds)]
    data = offline_data(store.arrays, np.concatenate([rewards for rewards, _ in resolved]), device)
    task, obs_dim, action_dim = store.attrs["task"], store.attrs["obs_dim"], store.attrs["action_dim"]
    model = BatchedIQL(cfg.iql.for_task(task), [x for s in seeds for x in s], obs_dim, action_dim, device)
    curve, elapsed = train_with_curve(
        model, lambda curve_success: train_iql(model, data, cfg.iql.steps, cfg.iql.eval_interval, curve_success),
        store, cfg, device)
    names = [p.out.name for p in live]
    begin = 0
    for paths, run_seeds, (_, reward_meta) in zip(live, seeds, resolved):
        members = range(begin, begin + len(run_seeds))
        begin += len(run_seeds)
        part = model if len(live) == 1 else model.select(members)
        meta = {"task": task, "target": str(paths.target), "obs_dim": obs_dim, "action_dim": action_dim, **reward_meta,
                "params": {"seed": cfg.seed, "device": cfg.device, "iql": to_params(cfg.iql), "eval": to_params(cfg.eval)}}
        timing = {"batched_with": [n for n in names if n != paths.out.name]} if len(live) > 1 else {}
        messages.append(save_run(part, meta, curve_members(curve, members), cfg.iql.steps, paths.out, paths.curves, "policy",
                                 elapsed, device, **timing))
    return "\n".join(messages)


def check_batchable(runs: Sequence[PolicyPaths]) -> None:
    """Runs trained as one model share a target store and write to distinct folders and curves."""
    if not runs:
        raise ValueError("no run to train")
    targets = {Path(p.target) for p in runs}
    if len(targets) > 1:
        raise ValueError(f"runs trained together must share one target store, got {sorted(map(str, targets))}")
    for what in ("out", "curves"):
        paths = [Path(getattr(p, what)) for p in runs]
        if len(set(paths)) < len(paths):
            raise ValueError(f"runs trained together need distinct --{what} paths, got {[str(x) for x in paths]}")


def curve_members(curve: list[dict], members: range) -> list[dict]:
    """The learning curve of ``members`` (a run's slice of a run-batched model): every per-member
    list cut to them, the step kept."""
    return [{k: v[members.start:members.stop] if isinstance(v, list) else v for k, v in row.items()} for row in curve]


def default_seeds(rewards: str, base_seed: int) -> list[int]:
    """A run's policy seeds are its reward models' seeds: read them from the rewards store."""
    if rewards in REWARD_SOURCES:
        return [base_seed]
    return [int(s) for s in read_store(rewards, "rewards")["seeds"]]


def resolve_rewards(spec: str, arrays: dict[str, np.ndarray], seeds: Sequence[int], cfg: IQLConfig) -> tuple[np.ndarray, dict]:
    """Per-seed rewards ``(S, N)`` from ``ground-truth``, ``constant`` (the label-free control:
    zero everywhere, so IQL reduces to behaviour cloning of the whole dataset) or a rewards store
    written by the reward stage (see :func:`stored_rewards`). With ``cfg.reward_cap_quantile`` set,
    ground-truth and stored rewards are capped per row and then normalised by the same return-range
    rule, so every reward source gets the one transform."""
    from pipeline.rl.iql import ground_truth_rewards

    n, s = len(arrays["actions"]), len(seeds)
    if spec == "ground-truth":
        raw = arrays["rewards"]
        if cfg.reward_cap_quantile is not None:
            raw = cap_at_quantile(raw, cfg.reward_cap_quantile)
        row = ground_truth_rewards(raw, arrays["episode_id"], cfg.normalise_ground_truth)
        return np.tile(row, (s, 1)), {"rewards": "ground-truth", "normalised": cfg.normalise_ground_truth,
                                      "reward_cap_quantile": cfg.reward_cap_quantile}
    if spec == "constant":
        return np.zeros((s, n), dtype=np.float32), {"rewards": "constant", "value": 0.0}
    return stored_rewards(spec, arrays["episode_id"], seeds, cfg)


def stored_rewards(path: str, episode_id: np.ndarray, seeds: Sequence[int], cfg: IQLConfig) -> tuple[np.ndarray, dict]:
    """A reward stage's rewards for IQL seeds ``seeds``. ``per_seed``: IQL seed s trains on reward
    model s (the store's ``normalised`` row of that seed). ``ensemble_mean``: every IQL seed trains
    on the mean of all the store's normalised rows, renormalised (an ensemble's reward, as PEBBLE)."""
    store = read_store(path, "rewards")
    n = len(episode_id)
    if store["normalised"].shape[1] != n:
        raise ArtifactError(f"{path}: rewards cover {store['normalised'].shape[1]} transitions, the target store has {n}")
    stored_seeds = [int(x) for x in store["seeds"]]
    meta = {"rewards": str(path), "reward_model": store.attrs.get("model"), "labels": store.attrs.get("labels"),
            "reward_models": cfg.reward_models, "reward_cap_quantile": cfg.reward_cap_quantile}
    cap = cfg.reward_cap_quantile
    if cfg.reward_models == "ensemble_mean":
        rewards = np.asarray(store["normalised"], dtype=np.float32).mean(axis=0, keepdims=True)
        meta["ensemble_seeds"] = stored_seeds
    else:
        missing = [x for x in seeds if x not in stored_seeds]
        if missing:
            raise ArtifactError(f"{path}: no reward model for seeds {missing} (store has seeds {stored_seeds})")
        rows = [stored_seeds.index(x) for x in seeds]
        rewards = np.asarray(store["raw" if cap is not None else "normalised"][rows], dtype=np.float32)
        meta["reward_scale"] = [float(store["scale"][r]) for r in rows]
    if cap is not None:
        rewards = cap_at_quantile(rewards, cap)
    if cap is not None or cfg.reward_models == "ensemble_mean":  # a new reward: scale it by the one rule
        rewards, scale = normalise(rewards, episode_id)
        meta["reward_scale"] = [float(x) for x in np.resize(scale, len(seeds))]
    return np.ascontiguousarray(np.broadcast_to(rewards, (len(seeds), n))), meta
