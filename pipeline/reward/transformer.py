"""Preference Transformer (Kim et al. 2023) and the Robust PT head (PEARL, Section 4.2).

One module is one seed's model; :class:`SeedEnsemble` stacks several of them and runs them as one
batched model with ``torch.func.vmap`` (each seed with its own parameters, inputs and dropout).

Trunk (as in PT's ``TransRewardModel``): states and actions embedded separately, a learned
within-segment timestep embedding added to both, tokens interleaved ``(a_1, s_1, a_2, s_2, ...)``,
LayerNorm, causal pre-LN GPT blocks, final LayerNorm, outputs read at the state tokens (the state
token of step t has seen every state and action up to t). Heads:

* ``pt``: the preference attention layer, switched ON (single head, bidirectional). A linear map
  gives a query, a key and a scalar value ``r_t`` (the per-step reward) per step; the segment score
  ``(1/H) sum_i sum_t softmax_t(<q_i, k_t>) r_t = sum_t w_t r_t`` feeds the Bradley-Terry predictor.
* ``rpt``: the preference attention layer replaced by two two-layer MLPs on the two halves of the
  embedding, one for the reward mean and one for the log-variance (softly clamped to
  ``[min_log_var, max_log_var]`` so the variance stays positive and finite).
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn
from torch.func import functional_call, stack_module_state, vmap

Head = Literal["pt", "rpt"]


@dataclass(frozen=True)
class Architecture:
    """Everything needed to rebuild a model from a checkpoint."""

    obs_dim: int
    action_dim: int
    segment_length: int
    head: Head = "pt"
    embed_dim: int = 256
    num_layers: int = 1
    num_heads: int = 4
    pref_attn_dim: int = 256
    dropout: float = 0.1
    min_log_var: float = -10.0
    max_log_var: float = 10.0

    def to_dict(self) -> dict:
        return asdict(self)


class CausalBlock(nn.Module):
    """A GPT-2 block: pre-LN causal multi-head self-attention and MLP, both residual."""

    def __init__(self, dim: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.heads = heads
        self.ln1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.ln2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim))
        self.attn_drop = nn.Dropout(dropout)
        self.resid_drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, length, dim = x.shape
        q, k, v = self.qkv(self.ln1(x)).split(dim, dim=-1)
        shape = (batch, length, self.heads, dim // self.heads)
        q, k, v = (t.reshape(shape).transpose(1, 2) for t in (q, k, v))
        scores = q @ k.transpose(-1, -2) / math.sqrt(dim // self.heads)
        causal = torch.ones(length, length, dtype=torch.bool, device=x.device).tril()
        scores = scores.masked_fill(~causal, float("-inf"))
        attn = self.attn_drop(scores.softmax(dim=-1))
        out = (attn @ v).transpose(1, 2).reshape(batch, length, dim)
        x = x + self.resid_drop(self.proj(out))
        return x + self.resid_drop(self.mlp(self.ln2(x)))


class RewardTransformer(nn.Module):
    """PT trunk plus the ``pt`` (preference attention) or ``rpt`` (Gaussian) head.

    ``forward(obs (B, H, d), act (B, H, a))`` returns a dict: ``reward (B, H)`` per-step reward
    (the mean for RPT), ``log_var (B, H)`` (RPT only), ``weights (B, H)`` the preference attention
    importance weights and ``score (B,)`` the segment score (weighted sum; PT only, RPT's score is
    the sum or mean of its reward means, see :func:`pipeline.reward.train.segment_score`).
    """

    def __init__(self, arch: Architecture) -> None:
        super().__init__()
        self.arch = arch
        dim = arch.embed_dim
        self.embed_state = nn.Linear(arch.obs_dim, dim)
        self.embed_action = nn.Linear(arch.action_dim, dim)
        self.embed_timestep = nn.Embedding(arch.segment_length, dim)
        self.embed_ln = nn.LayerNorm(dim)
        self.embed_drop = nn.Dropout(arch.dropout)
        self.blocks = nn.ModuleList(CausalBlock(dim, arch.num_heads, arch.dropout) for _ in range(arch.num_layers))
        self.final_ln = nn.LayerNorm(dim)
        if arch.head == "pt":
            self.pref_attn = nn.Linear(dim, 2 * arch.pref_attn_dim + 1)
        else:
            half = dim // 2
            self.mean_head = nn.Sequential(nn.Linear(half, half), nn.ReLU(), nn.Linear(half, 1))
            self.var_head = nn.Sequential(nn.Linear(half, half), nn.ReLU(), nn.Linear(half, 1))

    def trunk(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Hidden state at every state token, (B, H, D)."""
        batch, length, _ = obs.shape
        time = self.embed_timestep(torch.arange(length, device=obs.device))
        tokens = torch.stack([self.embed_action(act) + time, self.embed_state(obs) + time], dim=2)
        x = self.embed_drop(self.embed_ln(tokens.reshape(batch, 2 * length, -1)))
        for block in self.blocks:
            x = block(x)
        return self.final_ln(x).reshape(batch, length, 2, -1)[:, :, 1]

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> dict[str, torch.Tensor]:
        hidden = self.trunk(obs, act)
        if self.arch.head == "pt":
            return self._preference_attention(hidden)
        return self._gaussian(hidden)

    def _preference_attention(self, hidden: torch.Tensor) -> dict[str, torch.Tensor]:
        p = self.arch.pref_attn_dim
        query, key, value = self.pref_attn(hidden).split([p, p, 1], dim=-1)
        attn = (query @ key.transpose(-1, -2) / math.sqrt(p)).softmax(dim=-1)  # (B, H, H), no mask
        weights = attn.mean(dim=1)  # w_t = (1/H) sum_i softmax_i(t); sums to 1 over t
        reward = value.squeeze(-1)
        return {"reward": reward, "weights": weights, "score": (weights * reward).sum(-1)}

    def _gaussian(self, hidden: torch.Tensor) -> dict[str, torch.Tensor]:
        mean_half, var_half = hidden.chunk(2, dim=-1)
        raw = self.var_head(var_half).squeeze(-1)
        low, high = self.arch.min_log_var, self.arch.max_log_var
        log_var = high - F.softplus(high - raw)  # soft clamp from above, then from below
        log_var = low + F.softplus(log_var - low)
        reward = self.mean_head(mean_half).squeeze(-1)
        return {"reward": reward, "log_var": log_var}


def build_model(arch: Architecture, seed: int) -> RewardTransformer:
    """A freshly initialised model; the seed alone fixes its initial weights."""
    generator_state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    try:
        return RewardTransformer(arch)
    finally:
        torch.random.set_rng_state(generator_state)


class SeedEnsemble:
    """S models with stacked parameters, evaluated in one batched (vmapped) call.

    Parameters are plain leaf tensors with a leading seed axis, so an elementwise optimiser
    (AdamW) updates every seed independently. Dropout masks differ per seed
    (``randomness="different"``).
    """

    def __init__(self, models: list[RewardTransformer], device: str = "cpu") -> None:
        if not models:
            raise ValueError("SeedEnsemble needs at least one model")
        self.arch = models[0].arch
        self.size = len(models)
        params, buffers = stack_module_state([m.to(device) for m in models])
        self.params = {k: v.detach().clone().requires_grad_(True) for k, v in params.items()}
        self.buffers = buffers
        self._base = copy.deepcopy(models[0]).to("meta")

    def train(self, mode: bool = True) -> "SeedEnsemble":
        self._base.train(mode)
        return self

    def _call(self, params, buffers, obs, act):
        return functional_call(self._base, (params, buffers), (obs, act))

    def __call__(self, obs: torch.Tensor, act: torch.Tensor, shared_inputs: bool = False) -> dict[str, torch.Tensor]:
        """Inputs (S, B, H, d) per seed, or (B, H, d) for every seed with ``shared_inputs``."""
        in_dims = (0, 0, None, None) if shared_inputs else (0, 0, 0, 0)
        return vmap(self._call, in_dims=in_dims, randomness="different")(self.params, self.buffers, obs, act)

    def state_dict(self, index: int) -> dict[str, torch.Tensor]:
        """Seed ``index``'s weights as an ordinary state dict of :class:`RewardTransformer`."""
        merged = {**self.params, **self.buffers}
        return {k: v[index].detach().cpu().clone() for k, v in merged.items()}

    def models(self) -> list[RewardTransformer]:
        out = []
        for index in range(self.size):
            model = RewardTransformer(self.arch)
            model.load_state_dict(self.state_dict(index))
            out.append(model.eval())
        return out


def save_checkpoint(path, model: RewardTransformer, extra: dict | None = None) -> None:
    torch.save({"arch": model.arch.to_dict(), "state_dict": model.state_dict(), "extra": extra or {}}, path)


def load_checkpoint(path) -> tuple[RewardTransformer, dict]:
    """Rebuild a model saved by :func:`save_checkpoint`; returns (model in eval mode, extra)."""
    blob = torch.load(path, map_location="cpu", weights_only=True)
    model = RewardTransformer(Architecture(**blob["arch"]))
    model.load_state_dict(blob["state_dict"])
    return model.eval(), blob["extra"]
