"""Train a reward model (PT, RPT, PT+Semi: pipeline/reward/registry.py) for every seed of a run at
once, as one batched model.

Each seed s has its own initialisation (``build_model(arch, s)``), its own 10% held-out split and
minibatch order (``numpy.random.default_rng([s, stream])``), its own RPT noise (a torch generator
seeded with s) and its own dropout masks (a torch generator per seed, stream ``DROPOUT_STREAM``,
see :class:`SeedEnsemble`). The loss of the batch is the sum of the per-seed losses and AdamW is
elementwise, so seeds never interact: seed s of a batched run equals seed s trained alone, dropout
on or off, to floating-point tolerance (tests/test_reproducible.py, tests/test_reward_model.py).

Learning rate: linear warm-up over ``warmup_fraction`` of the steps, then cosine decay to 0.
The checkpoint kept per seed is the one with the lowest held-out preference CE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import torch
from tqdm import tqdm

from pipeline.artifacts import ArtifactError, Store, segment_steps
from pipeline.config import PTConfig, RPTConfig, SemiConfig
from pipeline.reward import registry
from pipeline.reward.losses import aggregate, preference_ce, pseudo_label_ce, rpt_loss
from pipeline.reward.transformer import Architecture, SeedEnsemble, build_model

MODEL_KINDS: tuple[str, ...] = registry.names()
SPLIT_STREAM, ORDER_STREAM, SEMI_STREAM, DROPOUT_STREAM = 0, 1, 2, 3


@dataclass
class PreferenceData:
    """Candidate segments of the target (K, H, .) and the labelled pairs (P,) indexing them."""

    seg_obs: np.ndarray
    seg_act: np.ndarray
    seg_return: np.ndarray  # ground-truth returns, metrics only
    first: np.ndarray
    second: np.ndarray
    label: np.ndarray
    oracle: np.ndarray

    @property
    def num_pairs(self) -> int:
        return len(self.label)


def segments_of(target: Store) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(obs, actions, true returns) of every candidate segment of a target store."""
    window = segment_steps(target)
    return target["observations"][window], target["actions"][window], target["rewards"][window].sum(-1)


def preference_data(labels: Store, target: Store) -> PreferenceData:
    """Join a label store with the target store whose segments it indexes."""
    seg_obs, seg_act, seg_return = segments_of(target)
    first, second = labels["first"].astype(np.int64), labels["second"].astype(np.int64)
    bad = (first < 0) | (second < 0) | (first >= len(seg_obs)) | (second >= len(seg_obs))
    if bad.any():
        raise ArtifactError(
            f"{labels.path}: {int(bad.sum())} pairs index segments outside the {len(seg_obs)} of {target.path} "
            "(label store made from another target store?)"
        )
    return PreferenceData(seg_obs, seg_act, seg_return, first, second,
                          labels["label"].astype(np.float32), labels["oracle_label"].astype(np.float32))


def architecture(kind: str, pt: PTConfig, rpt: RPTConfig, obs_dim: int, action_dim: int, segment_length: int) -> Architecture:
    return Architecture(
        obs_dim=obs_dim, action_dim=action_dim, segment_length=segment_length,
        head=registry.get(kind).head, embed_dim=pt.embed_dim, num_layers=pt.num_layers,
        num_heads=pt.num_heads, pref_attn_dim=pt.pref_attn_dim, dropout=pt.dropout,
        min_log_var=rpt.min_log_var, max_log_var=rpt.max_log_var,
    )


def segment_score(out: dict[str, torch.Tensor], rpt: RPTConfig) -> torch.Tensor:
    """The Bradley-Terry score of each segment: PT's weighted sum, RPT's aggregated reward means."""
    return out["score"] if "score" in out else aggregate(out["reward"], rpt.aggregate)


def split_pairs(num_pairs: int, holdout_fraction: float, seeds: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Per-seed (train (S, n_train), held-out (S, n_val)) pair indices."""
    n_val = max(1, int(round(holdout_fraction * num_pairs)))
    if num_pairs - n_val < 1:
        raise ValueError(f"{num_pairs} labelled pairs are too few to hold out {n_val} and still train")
    perms = np.stack([np.random.default_rng([s, SPLIT_STREAM]).permutation(num_pairs) for s in seeds])
    return perms[:, n_val:], perms[:, :n_val]


def lr_factor(step: int, total: int, warmup_fraction: float) -> float:
    warmup = int(warmup_fraction * total)
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


@dataclass
class TrainResult:
    ensemble: SeedEnsemble
    seeds: list[int]
    train_idx: np.ndarray
    val_idx: np.ndarray
    checkpoint_epoch: np.ndarray  # per seed: the epoch whose parameters the ensemble holds
    checkpoint_val_loss: np.ndarray  # per seed: its held-out CE
    history: list[dict] = field(default_factory=list)


def _stream_seed(seed: int, stream: int) -> int:
    """A torch seed for (seed, stream), derived as numpy's ``default_rng([seed, stream])`` is."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1, np.uint64)[0])


class _Batches:
    """Device copies of the data and per-seed generators."""

    def __init__(self, data: PreferenceData, seeds: list[int], device: str) -> None:
        self.obs = torch.as_tensor(data.seg_obs, device=device)
        self.act = torch.as_tensor(data.seg_act, device=device)
        self.first = torch.as_tensor(data.first, device=device)
        self.second = torch.as_tensor(data.second, device=device)
        self.label = torch.as_tensor(data.label, device=device)
        self.order_rngs = [np.random.default_rng([s, ORDER_STREAM]) for s in seeds]
        self.semi_rngs = [np.random.default_rng([s, SEMI_STREAM]) for s in seeds]
        self.noise_gens = [torch.Generator(device=device).manual_seed(s) for s in seeds]
        self.dropout_gens = [torch.Generator(device=device).manual_seed(_stream_seed(s, DROPOUT_STREAM)) for s in seeds]
        self.device = device

    def segments(self, seg: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.obs[seg], self.act[seg]

    def unlabeled_pairs(self, count: int) -> torch.Tensor:
        """(S, 2 * count) segment indices: ``count`` random pairs of distinct segments per seed."""
        k = len(self.obs)
        rows = []
        for rng in self.semi_rngs:
            a = rng.integers(0, k, size=count)
            b = (a + rng.integers(1, k, size=count)) % k  # never equal to a
            rows.append(np.concatenate([a, b]))
        return torch.as_tensor(np.stack(rows), device=self.device)

    def noise(self, shape: tuple[int, ...]) -> torch.Tensor:
        return torch.stack([torch.randn(shape, generator=g, device=self.device) for g in self.noise_gens])


Groups = Mapping[str, object]  # params group name (pt, rpt, pt_semi) -> its section


def pair_loss(ens: SeedEnsemble, batches: _Batches, pairs: torch.Tensor, kind: str, groups: Groups,
              training: bool) -> dict[str, torch.Tensor]:
    """Per-seed losses (S,) of the labelled pairs ``pairs (S, B)``, by the loss the registry names for ``kind``."""
    return registry.get(kind).loss_function()(ens, batches, pairs, groups, training)


def _labelled_segments(batches: _Batches, pairs: torch.Tensor) -> torch.Tensor:
    """(S, 2B) segment indices: every pair's first segments, then its second ones."""
    return torch.cat([batches.first[pairs], batches.second[pairs]], dim=1)


def pt_pair_loss(ens: SeedEnsemble, batches: _Batches, pairs: torch.Tensor, groups: Groups, training: bool) -> dict[str, torch.Tensor]:
    """PT: Bradley-Terry CE of the preference-attention scores."""
    size = pairs.shape[1]
    score = ens(*batches.segments(_labelled_segments(batches, pairs)), dropout=batches.dropout_gens)["score"]  # masks only in training mode
    ce = preference_ce(score[:, :size], score[:, size:], batches.label[pairs])
    return {"loss": ce, "ce_mean": ce}


def rpt_pair_loss(ens: SeedEnsemble, batches: _Batches, pairs: torch.Tensor, groups: Groups, training: bool) -> dict[str, torch.Tensor]:
    """RPT: the loss of PEARL Eq. 7-10 (pipeline/reward/losses.py) on the Gaussian head's rewards."""
    rpt: RPTConfig = groups["rpt"]
    size = pairs.shape[1]
    out = ens(*batches.segments(_labelled_segments(batches, pairs)), dropout=batches.dropout_gens)
    mean = out["reward"][:, : 2 * size].split(size, dim=1)
    log_var = out["log_var"][:, : 2 * size].split(size, dim=1)
    horizon = mean[0].shape[-1]
    noise = batches.noise((2, rpt.samples, size, horizon))
    return rpt_loss(mean, log_var, batches.label[pairs], (noise[:, 0], noise[:, 1]), rpt.lambda_, rpt.alpha, rpt.eta,
                    rpt.entropy_reduction, rpt.aggregate)


def pt_semi_pair_loss(ens: SeedEnsemble, batches: _Batches, pairs: torch.Tensor, groups: Groups, training: bool) -> dict[str, torch.Tensor]:
    """PT+Semi: PT's CE plus, in training, SURF's pseudo-label CE on random unlabelled pairs in the same pass."""
    if not training:
        return pt_pair_loss(ens, batches, pairs, groups, training)
    semi: SemiConfig = groups["pt_semi"]
    size = pairs.shape[1]
    seg = torch.cat([_labelled_segments(batches, pairs), batches.unlabeled_pairs(semi.unlabeled_batch)], dim=1)
    score = ens(*batches.segments(seg), dropout=batches.dropout_gens)["score"]
    ce = preference_ce(score[:, :size], score[:, size : 2 * size], batches.label[pairs])
    unl = score[:, 2 * size :]
    half = unl.shape[1] // 2
    semi_ce, ratio = pseudo_label_ce(unl[:, :half], unl[:, half:], semi.tau)
    return {"loss": ce + semi.lambda_semi * semi_ce, "ce_mean": ce, "semi_ce": semi_ce, "confident": ratio}


@torch.no_grad()
def held_out(ens: SeedEnsemble, batches: _Batches, val_idx: torch.Tensor, rpt: RPTConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-seed held-out preference CE and accuracy (ties excluded) of the mean predictor."""
    ens.train(False)
    size = val_idx.shape[1]
    seg = torch.cat([batches.first[val_idx], batches.second[val_idx]], dim=1)
    score = segment_score(ens(*batches.segments(seg)), rpt)
    first, second, label = score[:, :size], score[:, size:], batches.label[val_idx]
    ce = preference_ce(first, second, label)
    decided = label != 0.5
    correct = ((second > first).float() == label) & decided
    acc = correct.sum(-1) / decided.sum(-1).clamp(min=1)
    return ce, acc


def train_ensemble(data: PreferenceData, kind: str, pt: PTConfig, rpt: RPTConfig, semi: SemiConfig,
                   seeds: list[int], device: str = "cpu", progress: bool = True) -> TrainResult:
    """Train one model per seed, batched; return the ensemble holding each seed's checkpoint
    (``pt.checkpoint``: the final epoch's, or the lowest held-out CE's)."""
    registry.get(kind)  # an unknown kind fails here, before any work
    groups = {"pt": pt, "rpt": rpt, "pt_semi": semi}
    arch = architecture(kind, pt, rpt, data.seg_obs.shape[-1], data.seg_act.shape[-1], data.seg_obs.shape[1])
    ens = SeedEnsemble([build_model(arch, s) for s in seeds], device)
    batches = _Batches(data, seeds, device)
    train_np, val_np = split_pairs(data.num_pairs, pt.holdout_fraction, seeds)
    val_idx = torch.as_tensor(val_np, device=device)
    n_train = train_np.shape[1]
    steps_per_epoch = math.ceil(n_train / pt.batch_size)
    total = steps_per_epoch * pt.epochs
    opt = torch.optim.AdamW(list(ens.params.values()), lr=pt.lr, betas=pt.betas, weight_decay=pt.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda step: lr_factor(step, total, pt.warmup_fraction))
    best = {k: v.detach().clone() for k, v in ens.params.items()}
    best_loss = torch.full((len(seeds),), float("inf"), device=device)
    best_epoch = np.zeros(len(seeds), dtype=np.int64)
    history: list[dict] = []
    bar = tqdm(range(pt.epochs), desc=f"reward {kind} x{len(seeds)} seeds", unit="epoch", disable=not progress)
    for epoch in bar:
        order = np.stack([train_np[i, rng.permutation(n_train)] for i, rng in enumerate(batches.order_rngs)])
        ens.train(True)
        losses = []
        for start in range(0, n_train, pt.batch_size):
            pairs = torch.as_tensor(order[:, start : start + pt.batch_size], device=device)
            parts = pair_loss(ens, batches, pairs, kind, groups, training=True)
            opt.zero_grad(set_to_none=True)
            parts["loss"].sum().backward()
            opt.step()
            sched.step()
            losses.append({k: v.detach().cpu().numpy() for k, v in parts.items()})
        if (epoch + 1) % pt.eval_every and epoch + 1 != pt.epochs:
            continue
        val_loss, val_acc = held_out(ens, batches, val_idx, rpt)
        improved = val_loss < best_loss
        for name, value in ens.params.items():
            mask = improved.view(-1, *([1] * (value.dim() - 1)))
            best[name] = torch.where(mask, value.detach(), best[name])
        best_loss = torch.where(improved, val_loss, best_loss)
        best_epoch[improved.cpu().numpy()] = epoch
        record = {k: np.mean([x[k] for x in losses], axis=0).round(5).tolist() for k in losses[0]}
        record.update(epoch=epoch, val_loss=val_loss.cpu().numpy().round(5).tolist(), val_acc=val_acc.cpu().numpy().round(4).tolist())
        history.append(record)
        bar.set_postfix(loss=f"{np.mean(record['loss']):.3f}", val=f"{val_loss.mean():.3f}", acc=f"{val_acc.mean():.2f}")
    if pt.checkpoint == "best_heldout":
        with torch.no_grad():
            for name, value in ens.params.items():
                value.copy_(best[name])
        chosen_epoch, chosen_loss = best_epoch, best_loss
    else:
        chosen_epoch, chosen_loss = np.full(len(seeds), pt.epochs - 1, dtype=np.int64), val_loss
    ens.train(False)
    return TrainResult(ens, list(seeds), train_np, val_np, chosen_epoch, chosen_loss.cpu().numpy(), history)
