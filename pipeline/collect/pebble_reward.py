"""PEBBLE's reward model: an ensemble of MLPs r(s, a) trained with the Bradley-Terry loss.

Each member maps a state-action pair to a reward in (-1, 1) (tanh output, as BPref); a segment's
score is the sum over its steps, and P(second preferred) = sigmoid(R_second - R_first), the
Bradley-Terry model with label 1 = second preferred (the project's convention). Members are trained
on their own shuffles of the same feedback; their disagreement picks the next queries.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.config import PebbleConfig
from pipeline.rl.sac import adam


def reward_mlp(in_dim: int, hidden_dim: int, depth: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for _ in range(depth):
        layers += [nn.Linear(in_dim, hidden_dim), nn.LeakyReLU()]
        in_dim = hidden_dim
    return nn.Sequential(*layers, nn.Linear(in_dim, 1), nn.Tanh())


class RewardEnsemble(nn.Module):
    def __init__(self, obs_dim: int, action_dim: int, cfg: PebbleConfig, device: str = "cpu"):
        super().__init__()
        self.cfg, self.device = cfg, torch.device(device)
        self.members = nn.ModuleList(
            reward_mlp(obs_dim + action_dim, cfg.reward_hidden_dim, cfg.reward_hidden_depth)
            for _ in range(cfg.ensemble_size)
        )
        self.to(self.device)
        self.optimizer = adam(self.parameters(), cfg.reward_lr)

    def forward(self, sa: torch.Tensor) -> torch.Tensor:
        """Per-member rewards ``(E, *sa.shape[:-1])`` of state-action inputs ``(..., d)``."""
        return torch.stack([member(sa).squeeze(-1) for member in self.members])

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(x, dtype=torch.float32, device=self.device)

    def logits(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        """``(E, B)`` Bradley-Terry logits R_second - R_first of segments ``(B, H, d)``."""
        return self(second).sum(-1) - self(first).sum(-1)

    @torch.no_grad()
    def prob_second(self, first: np.ndarray, second: np.ndarray, chunk: int = 256) -> np.ndarray:
        """``(E, B)`` each member's P(second preferred)."""
        out = [
            torch.sigmoid(self.logits(self._tensor(first[i : i + chunk]), self._tensor(second[i : i + chunk])))
            for i in range(0, len(first), chunk)
        ]
        return torch.cat(out, dim=1).cpu().numpy()

    @torch.no_grad()
    def predict(self, sa: np.ndarray, chunk: int = 65536) -> np.ndarray:
        """Ensemble-mean reward of every row of ``sa (N, d)``: the relabelled replay reward."""
        out = [self(self._tensor(sa[i : i + chunk])).mean(0) for i in range(0, len(sa), chunk)]
        return torch.cat(out).cpu().numpy().astype(np.float32) if out else np.zeros(0, np.float32)

    def accuracy(self, first: np.ndarray, second: np.ndarray, labels: np.ndarray) -> float:
        """Share of non-tied pairs whose preferred side the ensemble-mean probability picks."""
        decided = labels != 0.5
        if not decided.any():
            return float("nan")
        prob = self.prob_second(first[decided], second[decided]).mean(0)
        return float(np.mean((prob > 0.5) == (labels[decided] > 0.5)))

    def train_sessions(self, first: np.ndarray, second: np.ndarray, labels: np.ndarray, rng: np.random.Generator) -> float:
        """Up to ``reward_epochs`` passes over all feedback, each member on its own shuffle (BPref);
        stops early once the ensemble's training accuracy exceeds ``reward_stop_accuracy``."""
        accuracy = 0.0
        for _ in range(self.cfg.reward_epochs):
            accuracy = self._epoch(first, second, labels, rng)
            if accuracy > self.cfg.reward_stop_accuracy:
                break
        return accuracy

    def _epoch(self, first: np.ndarray, second: np.ndarray, labels: np.ndarray, rng: np.random.Generator) -> float:
        n, batch = len(labels), self.cfg.reward_train_batch
        orders = np.stack([rng.permutation(n) for _ in self.members])  # (E, n)
        correct = np.zeros(len(self.members))
        for start in range(0, n, batch):
            idx = orders[:, start : start + batch]  # (E, b)
            x1, x2, y = self._tensor(first[idx]), self._tensor(second[idx]), self._tensor(labels[idx])
            logits = torch.stack([
                m(x2[e]).squeeze(-1).sum(-1) - m(x1[e]).squeeze(-1).sum(-1) for e, m in enumerate(self.members)
            ])
            loss = F.binary_cross_entropy_with_logits(logits, y, reduction="none").mean(1).sum()
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            with torch.no_grad():
                correct += ((logits > 0) == (y > 0.5)).float().sum(1).cpu().numpy()
        return float(correct.mean() / n)


def disagreement(prob_second: np.ndarray) -> np.ndarray:
    """Std over members of P(second preferred): PEBBLE's disagreement-based query score."""
    return prob_second.std(axis=0)
