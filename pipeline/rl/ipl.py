"""Inverse Preference Learning (Hejna and Sadigh 2023), IQL variant, all seeds batched in one model.

No reward model: the reward is implicit in the critic, ``r(s, a) = Q(s, a) - gamma * V(s')``. Each
step, per seed (following the IPL repo's ``research/algs/ipl_iql.py``):

* value: expectile regression of ``V(s)`` on the target critics' min Q, over the label pairs'
  segment transitions and offline transitions (mixed by ``value_replay_weight``);
* critic: Bradley-Terry cross-entropy of the segments' summed implicit rewards against the labels,
  plus ``chi2_coeff * mean(r^2)`` over segment and offline transitions (``chi2_replay_weight``),
  with ``V(s')`` held fixed;
* actor: advantage-weighted regression with ``exp(temperature * (Q_target - V))`` clipped at
  ``max_weight`` (``policy_replay_weight``); then Polyak-averaged target critics.

The value, actor and target updates are IQL's (``BatchedIQL._update_v`` / ``_update_policy`` /
``_update_target``, losses in :mod:`pipeline.rl.updates`), reduced over transitions by :func:`mix`.
The networks are those of :class:`~pipeline.rl.iql.BatchedIQL` (same modules and state dict), so
the checkpoint is the one ``pearl policy`` writes and ``pearl evaluate`` loads it unchanged.
Seeds own their initialisation, minibatch and segment-crop streams and the losses are summed over
seeds, so seed ``s`` of a batched run equals seed ``s`` trained alone (tests/test_ipl.py).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from pipeline.config import IPLConfig
from pipeline.rl.iql import BatchedIQL, Evaluator, OfflineData, SeedBatcher
from pipeline.rl.nets import repeat_members
from pipeline.rl.updates import advantage_weights

FEEDBACK_SALT = 53


@dataclass
class PreferencePairs:
    """Candidate segments ``(K, H, .)`` on one device and the labelled pairs ``(P,)`` indexing them."""

    seg_obs: torch.Tensor  # (K, H, d)
    seg_act: torch.Tensor  # (K, H, a)
    first: torch.Tensor  # (P,) long
    second: torch.Tensor  # (P,) long
    label: torch.Tensor  # (P,) 1 = second preferred, 0.5 = tie

    @classmethod
    def from_arrays(cls, seg_obs, seg_act, first, second, label, device: str = "cpu") -> "PreferencePairs":
        f32 = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32, device=device)  # noqa: E731
        i64 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.long, device=device)  # noqa: E731
        return cls(f32(seg_obs), f32(seg_act), i64(first), i64(second), f32(label))

    def __len__(self) -> int:
        return len(self.label)

    @property
    def segment_length(self) -> int:
        return self.seg_obs.shape[1]


def implicit_reward(q: torch.Tensor, next_v: torch.Tensor, mask: torch.Tensor, discount: float) -> torch.Tensor:
    """IPL's reward of a transition: ``Q(s, a) - gamma * mask * V(s')``."""
    # ALGO LOGIC (IPL, the inverse soft Bellman operator): r(s, a) = Q(s, a) - gamma * V(s')
    return q - discount * mask * next_v


def preference_loss(r_first: torch.Tensor, r_second: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Bradley-Terry cross-entropy per pair ``(...)`` from per-step rewards ``(..., L)``; label 1 = second preferred."""
    # ALGO LOGIC (IPL, Bradley-Terry on implicit rewards): P[second > first] = sigmoid(sum r_second - sum r_first)
    logits = r_second.sum(-1) - r_first.sum(-1)
    return F.binary_cross_entropy_with_logits(logits, label.expand_as(logits), reduction="none")


def chi2_penalty(r_first: torch.Tensor, r_second: torch.Tensor, r_replay: torch.Tensor, coeff: float, replay_weight: float) -> torch.Tensor:
    """``coeff * mean(r^2)``, segments and offline transitions mixed by ``replay_weight``; reduces the
    last two axes (pairs x steps or transitions) and keeps the leading ones."""
    # ALGO LOGIC (IPL's chi^2 regulariser): coeff * E[r(s, a)^2] over segment and offline transitions
    segments = 0.5 * (r_first.square().mean((-2, -1)) + r_second.square().mean((-2, -1)))
    return coeff * ((1 - replay_weight) * segments + replay_weight * r_replay.square().mean(-1))


class BatchedIPL(BatchedIQL):
    """IQL's networks (``cfg.iql_view()``) trained by IPL's losses; ``self.ipl`` holds the IPL settings."""

    def __init__(self, cfg: IPLConfig, seeds: Sequence[int], obs_dim: int, action_dim: int, device: str = "cpu"):
        super().__init__(cfg.iql_view(), seeds, obs_dim, action_dim, device)
        self.ipl = cfg

    @torch.no_grad()  # the value and actor updates differentiate by torch.func, the critic's in its own enable_grad
    def update_ipl(self, seg1: tuple[torch.Tensor, torch.Tensor], seg2: tuple[torch.Tensor, torch.Tensor], label: torch.Tensor,
                   replay: tuple[torch.Tensor, ...]) -> dict[str, torch.Tensor]:
        """One step. ``seg1/seg2``: (obs ``(S, B, L+1, d)``, actions ``(S, B, L+1, a)``) crops of
        each pair's segments, ``label (S, B)``; ``replay``: offline (obs, act, mask, next_obs),
        ``(S, N, .)``. Returns per-seed losses ``(S,)``."""
        cfg, n = self.ipl, self.num_seeds
        (o1, a1), (o2, a2) = seg1, seg2
        b, length = o1.shape[1], o1.shape[2] - 1
        r_obs, r_act, r_mask, r_next = replay
        flat = lambda x: x.reshape(n, b * length, x.shape[-1])  # noqa: E731
        obs = torch.cat([flat(o1[:, :, :-1]), flat(o2[:, :, :-1]), r_obs], 1)
        act = torch.cat([flat(a1[:, :, :-1]), flat(a2[:, :, :-1]), r_act], 1)
        next_obs = torch.cat([flat(o1[:, :, 1:]), flat(o2[:, :, 1:]), r_next], 1)
        mask = torch.cat([torch.ones(n, 2 * b * length, device=obs.device), r_mask], 1)
        split = [b * length, b * length, r_obs.shape[1]]
        mixed = lambda replay_weight: functools.partial(mix, split=split, replay_weight=replay_weight)  # noqa: E731
        obs_act = repeat_members(torch.cat([obs, act], -1), 2)

        # IQL's value, actor and target updates (pipeline/rl/updates.py) on the mixed transitions
        target_q = self._min_target_q(obs_act)  # (S, T)
        value_loss = self._update_v(obs, target_q, mixed(cfg.value_replay_weight))
        next_v = self.value(next_obs).squeeze(-1)
        pref_loss, chi2, accuracy, reward_mean = self._update_preference_critic(obs_act, next_v, mask, label, split, (b, length))
        adv_weight = advantage_weights(target_q, self.value(obs).squeeze(-1), cfg.temperature, cfg.max_weight)
        dropout_masks = self.actor.dropout_masks(obs.shape[1], self._dropout) if self._dropout else None
        actor_loss = self._update_policy(obs, act, adv_weight, dropout_masks, mixed(cfg.policy_replay_weight))
        self._update_target()
        return {"preference_loss": pref_loss, "chi2_loss": chi2, "value_loss": value_loss, "actor_loss": actor_loss,
                "pair_accuracy": accuracy, "reward_mean": reward_mean, "adv_weight": adv_weight.mean(1)}

    def _update_preference_critic(self, obs_act, next_v, mask, label, split, pairs_shape) -> tuple[torch.Tensor, ...]:
        """IPL's critic step: the implicit rewards' preference loss plus the chi^2 penalty, V(s') held
        fixed. By autograd rather than torch.func: functorch's gradient of
        ``binary_cross_entropy_with_logits`` differs from autograd's in the last bits, and IPL's
        results are those of autograd. Returns per-seed (preference loss, chi^2, pair accuracy, mean reward)."""
        with torch.enable_grad():
            total, (pref_loss, chi2, r1, r2, reward) = self._preference_critic_loss(obs_act, next_v, mask, label, split, pairs_shape)
            grads = torch.autograd.grad(total, list(self.critic.parameters()))
        self.critic_opt.apply(grads)
        accuracy = ((r2.sum(-1) > r1.sum(-1)).float() == label.unsqueeze(1)).float().mean((1, 2))
        return pref_loss, chi2, accuracy, reward.mean((1, 2))

    def _preference_critic_loss(self, obs_act, next_v, mask, label, split, pairs_shape):
        """(The loss summed over seeds, (per-seed preference loss, chi^2 penalty, segment rewards, all rewards))."""
        cfg, n = self.ipl, self.num_seeds
        q = self.critic(obs_act).view(n, 2, -1)
        reward = implicit_reward(q, next_v.unsqueeze(1), mask.unsqueeze(1), cfg.discount)  # (S, 2, T)
        r1, r2, rr = torch.split(reward, split, dim=2)
        r1, r2 = r1.reshape(n, 2, *pairs_shape), r2.reshape(n, 2, *pairs_shape)
        pref_loss = preference_loss(r1, r2, label.unsqueeze(1)).mean((1, 2))
        chi2 = chi2_penalty(r1, r2, rr, cfg.chi2_coeff, cfg.chi2_replay_weight).mean(1)
        return (pref_loss + chi2).sum(), tuple(t.detach() for t in (pref_loss, chi2, r1, r2, reward))


def mix(per_transition: torch.Tensor, split: list[int], replay_weight: float) -> torch.Tensor:
    """IPL's reduction of per-transition terms ``(S, T)`` to per-seed losses ``(S,)``: the two segment
    halves' means balanced against the offline transitions' mean by ``replay_weight``."""
    first, second, replay = torch.split(per_transition, split, dim=1)
    return (1 - replay_weight) * 0.5 * (first.mean(1) + second.mean(1)) + replay_weight * replay.mean(1)


class FeedbackBatcher:
    """Per seed: ``batch`` label pairs and one random crop start per pair (shared by its two segments;
    IPL's dataset draws one per batch), each seed from its own stream."""

    def __init__(self, seeds: Sequence[int], num_pairs: int, batch: int, segment_length: int, crop: int):
        self.rngs = [np.random.default_rng([int(s), FEEDBACK_SALT]) for s in seeds]
        self.num_pairs, self.batch, self.crop = num_pairs, batch, min(crop, segment_length)
        self.max_start = segment_length - self.crop

    def __call__(self) -> tuple[np.ndarray, np.ndarray]:
        draws = [(rng.integers(0, self.num_pairs, self.batch), rng.integers(0, self.max_start + 1, self.batch)) for rng in self.rngs]
        return np.stack([d[0] for d in draws]), np.stack([d[1] for d in draws])


def crop_segments(pairs: PreferencePairs, segments: torch.Tensor, starts: torch.Tensor, crop: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Observations and actions ``(S, B, crop, .)`` of ``segments (S, B)`` from ``starts (S, B)``."""
    steps = starts.unsqueeze(-1) + torch.arange(crop, device=starts.device)
    rows = segments.unsqueeze(-1).expand_as(steps)
    return pairs.seg_obs[rows, steps], pairs.seg_act[rows, steps]


def train_ipl(
    model: BatchedIPL,
    data: OfflineData,
    pairs: PreferencePairs,
    steps: int,
    eval_interval: int | None = None,
    evaluate: Evaluator | None = None,
    progress: bool = True,
) -> list[dict]:
    """Train for ``steps``; learning-curve rows as :func:`pipeline.rl.iql.train_iql` (``data.rewards`` is unused)."""
    if len(pairs) == 0:
        raise ValueError("IPL needs at least one labelled pair")
    cfg, device = model.ipl, data.actions.device
    replay = SeedBatcher(model.seeds, len(data), cfg.batch_size)
    feedback = FeedbackBatcher(model.seeds, len(pairs), cfg.feedback_batch_size, pairs.segment_length, cfg.segment_subsample)
    curve: list[dict] = []
    bar = tqdm(range(1, steps + 1), desc=f"IPL x{model.num_seeds} seeds", unit="step", disable=not progress, mininterval=2)
    for step in bar:
        idx = torch.as_tensor(replay(), device=device)
        pair_idx, starts = (torch.as_tensor(x, device=device) for x in feedback())
        seg1 = crop_segments(pairs, pairs.first[pair_idx], starts, feedback.crop)
        seg2 = crop_segments(pairs, pairs.second[pair_idx], starts, feedback.crop)
        losses = model.update_ipl(seg1, seg2, pairs.label[pair_idx],
                                  (data.observations[idx], data.actions[idx], data.masks[idx], data.next_observations[idx]))
        if evaluate is not None and eval_interval and (step % eval_interval == 0 or step == steps):
            success = evaluate(model)
            curve.append({"step": step, "success": [float(x) for x in success], **{k: v.tolist() for k, v in losses.items()}})
            bar.set_postfix(success=f"{np.mean(success):.2f}")
    return curve
