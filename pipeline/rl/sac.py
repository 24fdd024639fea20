"""Soft actor-critic (Haarnoja et al. 2018) as BPref runs it on Meta-World.

Tanh-squashed Gaussian actor whose log-std is squashed into ``[log_std_min, log_std_max]``, twin
Q critics with Polyak-averaged targets (updated every ``critic_target_update_every`` updates),
and a learned temperature aiming at entropy ``-action_dim``. Meta-World never terminates, so
every target bootstraps (time limits are not terminal). All randomness comes from the global
torch generator, which the PEBBLE checkpoint saves and restores.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.config import SACConfig


def mlp(in_dim: int, out_dim: int, hidden_dim: int, depth: int, activation: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    layers: list[nn.Module] = []
    for _ in range(depth):
        layers += [nn.Linear(in_dim, hidden_dim), activation()]
        in_dim = hidden_dim
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def adam(params, lr: float) -> torch.optim.Adam:
    """Fused Adam (one kernel for all parameters: ~4x less optimizer time on small nets); plain
    Adam on torch builds without the fused CPU kernel (< 2.4)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr)


def _orthogonal_init(module: nn.Module) -> None:
    """BPref's weight init: orthogonal weights, zero biases."""
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight)
        nn.init.zeros_(module.bias)


@dataclass
class Batch:
    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor  # (B, 1)
    next_obs: torch.Tensor
    not_done: torch.Tensor  # (B, 1): 1 unless the step was terminal (never on Meta-World)


class Actor(nn.Module):
    """Tanh-Gaussian policy: ``a = tanh(mu + std * eps)``."""

    def __init__(self, obs_dim: int, action_dim: int, cfg: SACConfig):
        super().__init__()
        self.net = mlp(obs_dim, 2 * action_dim, cfg.hidden_dim, cfg.hidden_depth)
        self.log_std_min, self.log_std_max = cfg.log_std_min, cfg.log_std_max
        self.apply(_orthogonal_init)

    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, log_std = self.net(obs).chunk(2, dim=-1)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(log_std) + 1)
        return mu, log_std

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action and its log-probability (tanh change of variables)."""
        mu, log_std = self.distribution(obs)
        pre_tanh = mu + log_std.exp() * torch.randn_like(mu)
        action = torch.tanh(pre_tanh)
        gaussian = -0.5 * ((pre_tanh - mu) / log_std.exp()).pow(2) - log_std - 0.5 * math.log(2 * math.pi)
        # log(1 - tanh(x)^2) written stably: 2 * (log 2 - x - softplus(-2x))
        squash = 2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh))
        return action, (gaussian - squash).sum(-1, keepdim=True)

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.distribution(obs)[0])


class TwinCritic(nn.Module):
    def __init__(self, obs_dim: int, action_dim: int, cfg: SACConfig):
        super().__init__()
        self.q1 = mlp(obs_dim + action_dim, 1, cfg.hidden_dim, cfg.hidden_depth)
        self.q2 = mlp(obs_dim + action_dim, 1, cfg.hidden_dim, cfg.hidden_depth)
        self.apply(_orthogonal_init)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, action], dim=-1)
        return self.q1(x), self.q2(x)


class SAC:
    """Actor, twin critics, their targets, the temperature and the optimisers of all three."""

    def __init__(self, obs_dim: int, action_dim: int, cfg: SACConfig, device: str = "cpu"):
        self.cfg, self.device = cfg, torch.device(device)
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.target_entropy = -float(action_dim)
        self.actor = Actor(obs_dim, action_dim, cfg).to(self.device)
        self.actor_opt = adam(self.actor.parameters(), cfg.actor_lr)
        self.log_alpha = torch.tensor(math.log(cfg.init_temperature), device=self.device, requires_grad=True)
        self.alpha_opt = adam([self.log_alpha], cfg.alpha_lr)
        self.reset_critic()
        self.num_updates = 0

    def reset_critic(self) -> None:
        """Fresh critics, targets and critic optimiser (PEBBLE does this after pre-training)."""
        self.critic = TwinCritic(self.obs_dim, self.action_dim, self.cfg).to(self.device)
        self.critic_target = TwinCritic(self.obs_dim, self.action_dim, self.cfg).to(self.device)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.critic_opt = adam(self.critic.parameters(), self.cfg.critic_lr)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.exp()

    @torch.no_grad()
    def act(self, obs, sample: bool) -> np.ndarray:
        """One action for one observation (numpy or tensor); stochastic when ``sample``."""
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
        action = self.actor.sample(obs_t)[0] if sample else self.actor.mean_action(obs_t)
        return action[0].cpu().numpy()

    def update(self, batch: Batch, update_actor: bool = True) -> dict[str, float]:
        """One gradient step of the critics, then (every ``actor_update_every``) actor and
        temperature, then (every ``critic_target_update_every``) the Polyak target update."""
        info = self.update_critic(batch)
        if update_actor and self.num_updates % self.cfg.actor_update_every == 0:
            info.update(self.update_actor_and_alpha(batch.obs))
        if self.num_updates % self.cfg.critic_target_update_every == 0:
            self.soft_update_target()
        self.num_updates += 1
        return info

    def update_critic(self, batch: Batch) -> dict[str, float]:
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(batch.next_obs)
            target_q1, target_q2 = self.critic_target(batch.next_obs, next_action)
            soft_value = torch.min(target_q1, target_q2) - self.alpha.detach() * next_log_prob
            target = batch.reward + batch.not_done * self.cfg.discount * soft_value
        q1, q2 = self.critic(batch.obs, batch.action)
        loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        return {"critic_loss": loss.item()}

    def update_actor_and_alpha(self, obs: torch.Tensor) -> dict[str, float]:
        action, log_prob = self.actor.sample(obs)
        self.critic.requires_grad_(False)  # the actor loss must not train the critics
        q1, q2 = self.critic(obs, action)
        self.critic.requires_grad_(True)
        actor_loss = (self.alpha.detach() * log_prob - torch.min(q1, q2)).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()
        info = {"actor_loss": actor_loss.item(), "entropy": -log_prob.mean().item()}
        if self.cfg.learnable_temperature:
            alpha_loss = (self.alpha * (-log_prob.detach() - self.target_entropy)).mean()
            self.alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_opt.step()
        info["alpha"] = self.alpha.item()
        return info

    @torch.no_grad()
    def soft_update_target(self) -> None:
        torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()), self.cfg.tau)

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])
        self.num_updates = state["num_updates"]
