"""Preference losses: Bradley-Terry CE (Eq. 2), RPT (Eq. 7-10) and SURF pseudo-labels.

Every function reduces only over the last (pair) axis, so leading axes (the seed axis of a
:class:`~pipeline.reward.transformer.SeedEnsemble`) survive: a (S, B) input gives an (S,) loss.
Scores of the pair's two segments are ``first`` and ``second``; label 1 means the second is
preferred, so the logit of "second preferred" is ``second - first``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

LOG_2PI_E = math.log(2 * math.pi * math.e)


def preference_ce(first: torch.Tensor, second: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Mean over pairs of CE(P[second > first], label); soft labels (0.5 ties) allowed."""
    return F.binary_cross_entropy_with_logits(second - first, label.expand_as(first), reduction="none").mean(-1)


def segment_entropy(log_var: torch.Tensor, reduction: str) -> torch.Tensor:
    """Entropy of a segment's per-step Gaussians (..., H) -> (...): their sum (joint) or mean."""
    per_step = 0.5 * (LOG_2PI_E + log_var)
    return per_step.sum(-1) if reduction == "sum" else per_step.mean(-1)


def aggregate(rewards: torch.Tensor, how: str) -> torch.Tensor:
    return rewards.sum(-1) if how == "sum" else rewards.mean(-1)


def rpt_loss(
    mean: tuple[torch.Tensor, torch.Tensor],
    log_var: tuple[torch.Tensor, torch.Tensor],
    label: torch.Tensor,
    noise: tuple[torch.Tensor, torch.Tensor],
    lambda_: float,
    alpha: float,
    eta: float,
    entropy_reduction: str = "sum",
    how: str = "sum",
) -> dict[str, torch.Tensor]:
    """The RPT loss L = CE(means) + lambda * mean_k CE(samples_k) + alpha * mean max(0, eta - h).

    ``mean``/``log_var``: per-step rewards of (first, second), each (..., B, H). ``noise``: standard
    normal draws for (first, second), each (..., K, B, H); samples are ``mean + sigma * noise``
    (the reparameterisation trick, so gradients reach both branches). The entropy floor is averaged
    over all 2B segments of the batch.
    """
    # ALGO LOGIC (PEARL Eq. 7): Bradley-Terry CE on the segments' reward means
    ce_mean = preference_ce(aggregate(mean[0], how), aggregate(mean[1], how), label)
    # ALGO LOGIC (Eq. 8-9): CE on K reparameterised reward samples, mean + sigma * noise
    sampled = [aggregate(m.unsqueeze(-3) + torch.exp(0.5 * v).unsqueeze(-3) * e, how) for m, v, e in zip(mean, log_var, noise)]
    ce_samples = preference_ce(sampled[0], sampled[1], label.unsqueeze(-2)).mean(-1)  # mean over K
    # ALGO LOGIC (Eq. 10): the entropy floor max(0, eta - h), then the weighted sum
    entropy = torch.stack([segment_entropy(v, entropy_reduction) for v in log_var], dim=-1)  # (..., B, 2)
    floor = F.relu(eta - entropy).flatten(-2).mean(-1)
    total = ce_mean + lambda_ * ce_samples + alpha * floor
    return {"loss": total, "ce_mean": ce_mean, "ce_samples": ce_samples, "floor": floor, "entropy": entropy.flatten(-2).mean(-1)}


def pseudo_label_ce(first: torch.Tensor, second: torch.Tensor, tau: float) -> tuple[torch.Tensor, torch.Tensor]:
    """SURF: CE against the model's own hard labels on pairs whose confidence exceeds ``tau``.

    Returns (loss averaged over the confident pairs, fraction of confident pairs). The pseudo-label
    carries no gradient; the loss is 0 when no pair is confident.
    """
    logit = second - first
    prob = torch.sigmoid(logit)
    confident = (torch.maximum(prob, 1 - prob) > tau).to(logit.dtype).detach()
    pseudo = (logit > 0).to(logit.dtype).detach()
    per_pair = F.binary_cross_entropy_with_logits(logit, pseudo, reduction="none")
    count = confident.sum(-1)
    return (per_pair * confident).sum(-1) / (count + 1e-4), count / logit.shape[-1]
