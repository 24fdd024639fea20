"""reward@<run>: train PT / RPT / PT+Semi for every seed of a run on one label set, relabel the target."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline import not_applicable
from pipeline.artifacts import ArtifactError, Store, check_labels_match_target, read_store, write_store
from pipeline.atomic import atomic_dir, atomic_write_text, fault_point
from pipeline.config import Config, heldout_pairs, resolve_device
from pipeline.reward import registry as reward_registry


@dataclass(frozen=True)
class RewardPaths:
    labels: Path  # label store
    target: Path  # target store whose segments the labels index
    model: str  # pt | rpt | pt_semi
    seeds: tuple[int, ...]  # trained together as one batched model
    out: Path  # folder: seed<s>.pt checkpoints and rewards.zarr; its name is the run's name
    metrics: Path  # metrics JSON


def run(cfg: Config, paths: RewardPaths) -> str:
    """Train the run's reward models, write their checkpoints, the relabelled-reward store and the
    metrics; a label set that is not applicable gets records instead."""
    out, run_name = paths.out, paths.out.name
    label_store, target_store = read_store(paths.labels, "labels"), read_store(paths.target, "target")
    if (reason := not_applicable.label_set_reason(label_store)) is not None:  # a cell DVC's matrix cannot skip
        not_applicable.write_folder(out, run_name, reason)
        not_applicable.write_metrics(paths.metrics, run_name, reason)
        return f"wrote {out}: not applicable ({reason})"
    check_labels_match_target(label_store, target_store)
    pairs = len(label_store["label"])
    if pairs - heldout_pairs(pairs, cfg.pt.holdout_fraction) < 1:
        raise ArtifactError(f"{paths.labels}: {pairs} labelled pairs leave none to train on after holding out "
                            f"pt.holdout_fraction = {cfg.pt.holdout_fraction} of them (at least one)")
    result = train_and_relabel(label_store, target_store, cfg, paths.model, list(paths.seeds), out,
                               resolve_device(cfg.device), provenance(cfg, paths.model), run_name)
    atomic_write_text(paths.metrics, json.dumps(result, indent=2) + "\n")
    return (f"wrote {out} and {paths.metrics}: held-out acc {result['heldout_accuracy']:.3f}, oracle acc (all pairs) "
            f"{result['oracle_accuracy_all_pairs']:.3f}, return pearson {result['return_pearson']:.3f}")


def provenance(cfg: Config, model: str) -> dict:
    """The params a run's checkpoints and store record: the seed, the device and the model's params groups."""
    return {"seed": cfg.seed, "device": cfg.device, **reward_registry.provenance(cfg, model)}


def train_and_relabel(labels: Store, target: Store, cfg: Config, kind: str, seeds: list[int], out_dir: Path,
                      device: str, params: dict, run: str) -> dict:
    """Train every seed, write checkpoints and the relabelled-reward store, return the metrics."""
    import torch

    from pipeline.malloc import retain_freed_memory
    from pipeline.reward.metrics import reward_metrics, segment_predictions, with_success_separation
    from pipeline.reward.relabel import predict_rewards
    from pipeline.reward.train import preference_data, train_ensemble
    from pipeline.reward.transformer import save_checkpoint
    from pipeline.scaling import normalise

    retain_freed_memory()  # the attention maps are re-allocated every step: no mmap/munmap per tensor
    pt, rpt, semi = cfg.pt, cfg.rpt, cfg.pt_semi
    if pt.threads:
        torch.set_num_threads(pt.threads)
    data = preference_data(labels, target)
    result = train_ensemble(data, kind, pt, rpt, semi, seeds, device)
    scores, sums = segment_predictions(result.ensemble, data, rpt, pt.relabel_batch, device)
    metrics = {"run": run, "model": kind, **reward_metrics(result, data, scores, sums)}
    # the whole folder (checkpoints and rewards of this run only) is built beside out_dir and swapped
    # in as one unit: a kill never leaves one run's checkpoints beside another run's rewards
    with atomic_dir(out_dir) as building:
        for seed, model in zip(seeds, result.ensemble.models()):
            save_checkpoint(building / f"seed{seed}.pt", model, {"seed": seed, "model": kind, "run": run, "params": params})
        fault_point("reward-checkpoints", out_dir)
        raw = predict_rewards(result.ensemble, target["observations"], target["actions"], target["episode_id"],
                              pt.relabel_batch, device)
        normalised, scale = normalise(raw, target["episode_id"])
        metrics = with_success_separation(metrics, normalised, target["episode_id"], target["success"])
        attrs = {
            "run": run, "model": kind, "target_task": target.attrs["task"], "labels": str(labels.path),
            "label_method": labels.attrs.get("method"), "source_task": labels.attrs.get("source_task"),
            "segment_length": int(target.attrs["segment_length"]), "params": params,
            "seeds": list(seeds), "history": result.history, "checkpoints": [f"seed{s}.pt" for s in seeds],
        }
        arrays = {"raw": raw, "normalised": normalised, "scale": scale, "seeds": np.asarray(seeds, dtype=np.int64)}
        write_store(building / "rewards.zarr", "rewards", arrays, attrs)
    return metrics
