"""The losses and the target update that IQL and IPL share, as pure functions of tensors.

Shapes follow the batched learners: ``(S, T)`` per seed and transition, twin critics ``(S, 2, T)``.
The functions return per-element terms; the learner reduces them to per-seed losses ``(S,)`` (IQL: a
minibatch mean; IPL: its segment/offline mix), so one formula serves both. They hold no host sync,
so :class:`~pipeline.rl.iql.BatchedIQL`'s step still compiles as one graph.

Equations are numbered as in Kostrikov et al. 2022 (IQL) and Hejna and Sadigh 2023 (IPL).
"""

from __future__ import annotations

from typing import Iterable

import torch


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """Element-wise asymmetric squared loss of ``diff = target - V``: weight tau above, 1 - tau below."""
    # ALGO LOGIC (IQL Eq. 5): L_2^tau(u) = |tau - 1(u < 0)| u^2, u = min Q_target(s, a) - V(s)
    return torch.where(diff > 0, expectile, 1 - expectile) * diff.square()


def advantage_weights(target_q: torch.Tensor, value: torch.Tensor, temperature: float, max_weight: float) -> torch.Tensor:
    """AWR's per-transition weights, held fixed in the actor's loss."""
    # ALGO LOGIC (IQL Eq. 7): exp(beta * (Q_target(s, a) - V(s))), clipped at max_weight
    return torch.exp((target_q - value) * temperature).clamp(max=max_weight)


def awr_actor_loss(adv_weight: torch.Tensor, log_prob: torch.Tensor) -> torch.Tensor:
    """Advantage-weighted regression of the actor, per transition."""
    # ALGO LOGIC (IQL Eq. 7): -exp(beta * A(s, a)) * log pi(a | s)
    return -(adv_weight * log_prob)


def td_target(reward: torch.Tensor, mask: torch.Tensor, next_value: torch.Tensor, discount: float) -> torch.Tensor:
    """The critics' regression target; ``mask`` is 0 where the episode terminated."""
    # ALGO LOGIC (IQL Eq. 6): r + gamma * V(s')
    return reward + discount * mask * next_value


def q_loss(q: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-seed loss ``(S,)`` of twin critics ``q (S, 2, B)`` against ``target (S, B)``: each twin's
    mean squared error, summed over the twins."""
    # ALGO LOGIC (IQL Eq. 6): E[(r + gamma V(s') - Q(s, a))^2] for each of the twin critics
    return (q - target.unsqueeze(1)).square().mean(dim=2).sum(dim=1)


def polyak_update(target: Iterable[torch.Tensor], source: Iterable[torch.Tensor], tau: float) -> None:
    """Move each target tensor toward its source, in place."""
    # ALGO LOGIC: Polyak-averaged target critics, theta' <- (1 - tau) theta' + tau theta
    torch._foreach_lerp_(list(target), list(source), tau)
