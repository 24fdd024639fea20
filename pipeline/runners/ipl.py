"""ipl@<run>: Inverse Preference Learning on the target dataset and one label set (no reward model)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline import not_applicable
from pipeline.artifacts import check_labels_match_target, read_store
from pipeline.config import Config, resolve_device, to_params
from pipeline.runners.policy_folder import save_run, train_with_curve, write_not_applicable


@dataclass(frozen=True)
class IPLPaths:
    labels: Path  # label store
    target: Path  # target store whose segments the labels index
    out: Path  # policy folder, as `pearl policy`'s; its name is the run's name
    curves: Path  # learning-curve TSV (JSON beside)
    seeds: tuple[int, ...]  # trained together


def run(cfg: Config, paths: IPLPaths) -> str:
    """Train IPL (an IQL variant) for every seed at once and write the policy folder, curve and timings."""
    import torch

    from pipeline.malloc import retain_freed_memory
    from pipeline.reward.train import preference_data
    from pipeline.rl.iql import offline_data
    from pipeline.rl.ipl import BatchedIPL, PreferencePairs, train_ipl

    retain_freed_memory()  # as the policy stage: each step re-allocates its activations
    seeds = list(paths.seeds)
    if cfg.ipl.threads:
        torch.set_num_threads(cfg.ipl.threads)
    device = resolve_device(cfg.device)
    store, label_store = read_store(paths.target, "target"), read_store(paths.labels, "labels")
    if (reason := not_applicable.label_set_reason(label_store)) is not None:  # a cell DVC's matrix cannot skip
        return write_not_applicable(paths.out, paths.curves, reason)
    check_labels_match_target(label_store, store)
    prefs = preference_data(label_store, store)
    pairs = PreferencePairs.from_arrays(prefs.seg_obs, prefs.seg_act, prefs.first, prefs.second, prefs.label, device)
    n_steps = len(store.arrays["actions"])
    data = offline_data(store.arrays, np.zeros((len(seeds), n_steps), np.float32), device)  # IPL needs no rewards
    task, obs_dim, action_dim = store.attrs["task"], store.attrs["obs_dim"], store.attrs["action_dim"]
    model = BatchedIPL(cfg.ipl, seeds, obs_dim, action_dim, device)
    curve, elapsed = train_with_curve(
        model, lambda curve_success: train_ipl(model, data, pairs, cfg.ipl.steps, cfg.ipl.eval_interval, curve_success),
        store, cfg, device)
    meta = {"task": task, "target": str(paths.target), "obs_dim": obs_dim, "action_dim": action_dim,
            "rewards": "ipl (implicit)", "labels": str(paths.labels), "label_method": label_store.attrs.get("method"),
            "num_pairs": len(pairs), "params": {"seed": cfg.seed, "device": cfg.device, "ipl": to_params(cfg.ipl), "eval": to_params(cfg.eval)}}
    return save_run(model, meta, curve, cfg.ipl.steps, paths.out, paths.curves, "ipl", elapsed, device)
