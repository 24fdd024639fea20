"""Preference Transformer (Kim et al. 2023) and the Robust PT head (PEARL, Section 4.2).

One module is one seed's model; :class:`SeedEnsemble` stacks several of them and runs them as one
batched model with ``torch.func.vmap`` (each seed with its own parameters, inputs and dropout masks,
the masks drawn from that seed's own generator, so they do not depend on the other seeds).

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
import functools
import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn
from torch.func import functional_call, stack_module_state, vmap

from pipeline.reward.registry import Head  # pt | rpt: the reward models name theirs in the registry


@dataclass(frozen=True)
class Architecture:
    """Everything needed to rebuild a model from a checkpoint. No defaults: the values come from the
    params (``pt`` and ``rpt``, see :func:`pipeline.reward.train.architecture`) or a checkpoint."""

    obs_dim: int
    action_dim: int
    segment_length: int
    head: Head
    embed_dim: int
    num_layers: int
    num_heads: int
    pref_attn_dim: int
    dropout: float
    min_log_var: float
    max_log_var: float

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

    def forward(self, x: torch.Tensor, masks: tuple[torch.Tensor, ...] | None = None, last_only: bool = False) -> torch.Tensor:
        """``masks``: scaled keep masks of (attention, attention output, MLP output), see :func:`dropout_shapes`.
        ``last_only``: the output at the last token alone, (B, 1, D): relabelling reads no other, and
        the last token attends to every key, so it needs no causal mask."""
        attn_mask, attn_out_mask, mlp_out_mask = masks or (None, None, None)
        batch, length, dim = x.shape
        h = self.ln1(x)
        if last_only:  # keys and values of every token, the query of the last one only
            weight, bias = self.qkv.weight, self.qkv.bias
            q = F.linear(h[:, -1:], weight[:dim], bias[:dim])
            k, v = F.linear(h, weight[dim:], bias[dim:]).split(dim, dim=-1)
            x = x[:, -1:]
        else:
            q, k, v = self.qkv(h).split(dim, dim=-1)
        head_dim = dim // self.heads
        # the 1/sqrt(d) scale on the queries, not on the (T x T) scores: one pass less over the largest tensor
        q = (q / math.sqrt(head_dim)).reshape(batch, -1, self.heads, head_dim).transpose(1, 2)
        k, v = (t.reshape(batch, length, self.heads, head_dim).transpose(1, 2) for t in (k, v))
        scores = q @ k.transpose(-1, -2)
        if not last_only:  # an additive causal mask: under vmap, masked_fill copies the scores first
            scores = scores + causal_bias(length, x.device)
        attn = _dropout(self.attn_drop, scores.softmax(dim=-1), attn_mask)
        out = (attn @ v).transpose(1, 2).reshape(batch, x.shape[1], dim)
        x = x + _dropout(self.resid_drop, self.proj(out), attn_out_mask)
        return x + _dropout(self.resid_drop, self.mlp(self.ln2(x)), mlp_out_mask)


@functools.lru_cache(maxsize=8)
def causal_bias(length: int, device: torch.device) -> torch.Tensor:
    """(T, T): 0 where a query may attend (keys up to its own position), -inf above the diagonal."""
    return torch.full((length, length), float("-inf"), device=device).triu(1)


def _dropout(module: nn.Dropout, x: torch.Tensor, scaled_keep: torch.Tensor | None) -> torch.Tensor:
    """Inverted dropout with a given mask (0 or 1 / keep, :func:`keep_mask`), else the module's own
    (global-RNG) draw."""
    if scaled_keep is None or not module.training or module.p == 0:
        return module(x)
    return x * scaled_keep  # one full-size product each way, as F.dropout


KEEP_LEVELS = 2**16  # a keep mask compares 16-bit draws: keep probabilities are multiples of 1/65536


def keep_mask(shape: tuple[int, ...], keep: float, generator: torch.Generator) -> torch.Tensor:
    """Inverted-dropout mask of ``shape`` from ``generator``: ``1 / keep`` with probability ``keep``
    (rounded to a multiple of 1/65536), else 0. Each 64-bit draw gives four 16-bit uniforms: at
    the quick shapes the attention masks are ~36M elements per step, and a float draw per element
    (``torch.rand``) took 3x as long."""
    if not 0 < keep <= 1:
        raise ValueError(f"keep probability {keep} is outside (0, 1]: pt.dropout must lie in [0, 1)")
    count = math.prod(shape)
    # the whole int64 range (random_() leaves the sign bit 0, which would bias every fourth 16-bit lane)
    words = torch.randint(-2**63, 2**63 - 1, ((count + 3) // 4,), dtype=torch.int64, generator=generator, device=generator.device)
    # int16 draws are uniform on [-32768, 32767]; `<=` keeps the bound itself in int16 range at keep = 1
    highest_kept = round(keep * KEEP_LEVELS) - KEEP_LEVELS // 2 - 1
    kept = words.view(torch.int16)[:count].view(shape) <= highest_kept
    return torch.where(kept, 1.0 / keep, 0.0)


def dropout_shapes(arch: "Architecture", batch: int, length: int) -> list[tuple[int, ...]]:
    """Shapes of the keep masks of one forward pass on ``batch`` segments of ``length`` steps, in the
    order :meth:`RewardTransformer.trunk` uses them: embeddings, then per block (attention
    probabilities, attention output, MLP output)."""
    tokens, dim = 2 * length, arch.embed_dim
    per_block = [(batch, arch.num_heads, tokens, tokens), (batch, tokens, dim), (batch, tokens, dim)]
    return [(batch, tokens, dim)] + per_block * arch.num_layers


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

    def trunk(self, obs: torch.Tensor, act: torch.Tensor, masks: list[torch.Tensor] | None = None,
              last_only: bool = False) -> torch.Tensor:
        """Hidden state at every state token, (B, H, D), or at the last one, (B, 1, D), with
        ``last_only``; ``masks`` as :func:`dropout_shapes` lists them."""
        batch, length, _ = obs.shape
        time = self.embed_timestep(torch.arange(length, device=obs.device))
        tokens = torch.stack([self.embed_action(act) + time, self.embed_state(obs) + time], dim=2)
        x = _dropout(self.embed_drop, self.embed_ln(tokens.reshape(batch, 2 * length, -1)), masks[0] if masks else None)
        for i, block in enumerate(self.blocks):
            final = last_only and i == len(self.blocks) - 1
            x = block(x, tuple(masks[1 + 3 * i : 4 + 3 * i]) if masks else None, last_only=final)
        if last_only:  # the last token is step H's state token
            return self.final_ln(x[:, -1:])
        return self.final_ln(x).reshape(batch, length, 2, -1)[:, :, 1]

    def forward(self, obs: torch.Tensor, act: torch.Tensor, masks: list[torch.Tensor] | None = None,
                last_only: bool = False) -> dict[str, torch.Tensor]:
        """``last_only`` (relabelling): ``reward (B, 1)`` at the last step only; PT's score and weights
        then cover that step alone and mean nothing."""
        hidden = self.trunk(obs, act, masks, last_only)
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
    (AdamW) updates every seed independently. In training, seed s's dropout masks are drawn from
    ``dropout[s]``, its own generator, before the batched call, so seed s draws the same masks in
    any batch of seeds (without generators: vmap's ``randomness="different"`` on the global RNG).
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

    def _call(self, params, buffers, obs, act, masks, last_only=False):
        return functional_call(self._base, (params, buffers), (obs, act, masks), {"last_only": last_only})

    def __call__(self, obs: torch.Tensor, act: torch.Tensor, shared_inputs: bool = False,
                 dropout: list[torch.Generator] | None = None, last_only: bool = False) -> dict[str, torch.Tensor]:
        """Inputs (S, B, H, d) per seed, or (B, H, d) for every seed with ``shared_inputs``;
        ``dropout``: one generator per seed for the training-mode dropout masks; ``last_only``: the
        outputs at the last step only (see :meth:`RewardTransformer.forward`)."""
        masks = self._dropout_masks(dropout, obs.shape[-3], obs.shape[-2], obs.device)
        data_dim = None if shared_inputs else 0
        in_dims = (0, 0, data_dim, data_dim, None if masks is None else 0)
        call = functools.partial(self._call, last_only=last_only)
        return vmap(call, in_dims=in_dims, randomness="different")(self.params, self.buffers, obs, act, masks)

    def _dropout_masks(self, generators: list[torch.Generator] | None, batch: int, length: int,
                       device: torch.device) -> list[torch.Tensor] | None:
        """Per mask site, the stacked (S, ...) scaled keep masks, seed s's drawn from ``generators[s]``."""
        if generators is None or not self._base.training or self.arch.dropout == 0:
            return None
        if len(generators) != self.size:
            raise ValueError(f"{len(generators)} dropout generators for {self.size} seeds")
        keep = 1.0 - self.arch.dropout
        shapes = dropout_shapes(self.arch, batch, length)
        per_seed = [[keep_mask(shape, keep, g) for shape in shapes] for g in generators]
        return [torch.stack(site) for site in zip(*per_seed)]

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
    from pipeline.atomic import atomic_torch_save  # never a truncated file

    atomic_torch_save({"arch": model.arch.to_dict(), "state_dict": model.state_dict(), "extra": extra or {}}, path)


def load_checkpoint(path) -> tuple[RewardTransformer, dict]:
    """Rebuild a model saved by :func:`save_checkpoint`; returns (model in eval mode, extra)."""
    blob = torch.load(path, map_location="cpu", weights_only=True)
    model = RewardTransformer(Architecture(**blob["arch"]))
    model.load_state_dict(blob["state_dict"])
    return model.eval(), blob["extra"]
