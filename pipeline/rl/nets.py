"""Ensemble networks: one independent MLP per member, evaluated for all members in one batched matmul.

Every tensor carries the member dimension first: inputs ``(E, B, d)``, weights ``(E, d_in, d_out)``.
Members never mix: losses are summed over members, so each member's gradient (and, with an
element-wise optimiser such as Adam, each member's update) is exactly what it would be alone.
Initialisation and dropout masks come from one ``torch.Generator`` per *seed*, so a seed's networks
do not depend on which other seeds share the batch (tested in tests/test_iql.py).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn


class EnsembleLinear(nn.Module):
    """``members`` independent affine maps ``x[e] @ W[e] + b[e]``. With ``compute_dtype`` (bfloat16)
    the product runs on ``x`` and ``W`` rounded to it, as mixed precision does; parameters, gradients
    and the bias stay float32."""

    def __init__(self, members: int, in_features: int, out_features: int, compute_dtype: torch.dtype | None = None):
        super().__init__()
        self.members, self.in_features, self.out_features = members, in_features, out_features
        self.compute_dtype = compute_dtype
        self.weight = nn.Parameter(torch.empty(members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(members, 1, out_features))

    def initialise_member(self, member: int, generator: torch.Generator) -> None:
        """nn.Linear's default: U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weight and bias."""
        bound = 1.0 / math.sqrt(self.in_features)
        with torch.no_grad():
            for param in (self.weight, self.bias):
                values = torch.rand(param.shape[1:], generator=generator, dtype=param.dtype)
                param[member].copy_((values * 2 - 1) * bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # bmm + add, not baddbmm: compiled, the bias joins the ReLU's loop instead of a copy into the output
        if self.compute_dtype is None:
            return torch.bmm(x, self.weight) + self.bias
        return torch.bmm(x.to(self.compute_dtype), self.weight.to(self.compute_dtype)).float() + self.bias


class EnsembleMLP(nn.Module):
    """ReLU MLP per member; ``copies`` members per seed (2 for twin critics), laid out seed-major.
    ``compute_dtype`` applies to every layer but the output one: a bfloat16 output would round
    Q(s, a) ~ 100 by ~0.4, more than the advantages IQL weighs by, and the output layer is a
    negligible share of the FLOPs."""

    def __init__(self, seeds: int, copies: int, in_dim: int, hidden: Sequence[int], out_dim: int, dropout: float = 0.0,
                 compute_dtype: torch.dtype | None = None):
        super().__init__()
        self.seeds, self.copies, self.dropout = seeds, copies, dropout
        dims = [in_dim, *hidden, out_dim]
        last = len(dims) - 2
        self.layers = nn.ModuleList(EnsembleLinear(seeds * copies, a, b, None if i == last else compute_dtype)
                                    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])))

    def initialise(self, generators: Sequence[torch.Generator]) -> None:
        """Draw seed ``s``'s members from ``generators[s]``, layer by layer, copy by copy."""
        for seed, gen in enumerate(generators):
            for copy in range(self.copies):
                for layer in self.layers:
                    layer.initialise_member(seed * self.copies + copy, gen)

    def forward(self, x: torch.Tensor, dropout_masks: Sequence[torch.Tensor] | None = None) -> torch.Tensor:
        """``x``: ``(seeds * copies, B, in_dim)``; ``dropout_masks`` (training only) from :meth:`dropout_masks`."""
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = torch.relu(x)
                if dropout_masks is not None:
                    x = x * dropout_masks[i]
        return x

    def dropout_masks(self, batch: int, generators: Sequence[torch.Generator]) -> list[torch.Tensor] | None:
        """Inverted-dropout masks ``(members, batch, width)`` per hidden layer, one stream per seed (so
        masks do not depend on batch mates), drawn before the forward pass so that a compiled step
        takes them as inputs (a compiled graph cannot draw from a ``torch.Generator``)."""
        if self.dropout == 0:
            return None
        keep = 1.0 - self.dropout
        device = self.layers[0].weight.device
        return [
            torch.stack([torch.rand((batch, layer.out_features), generator=generators[m // self.copies], device=device) < keep
                         for m in range(layer.members)]).float() / keep
            for layer in self.layers[:-1]
        ]


def native_bfloat16(device: str | torch.device) -> bool:
    """Whether bfloat16 products run natively (a CUDA GPU with bfloat16 units; a CPU with AVX512-BF16
    or AMX, through oneDNN): elsewhere they are emulated, ~20x slower than float32 on an AVX2 CPU."""
    if torch.device(device).type == "cuda":
        return torch.cuda.is_bf16_supported(including_emulation=False)
    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


def resolve_matmul_dtype(matmul_dtype: str, device: str | torch.device) -> str:
    """``iql.matmul_dtype`` as run on ``device``: ``auto`` is bfloat16 where it is native, else float32."""
    if matmul_dtype != "auto":
        return matmul_dtype
    return "bfloat16" if native_bfloat16(device) else "float32"


def repeat_members(x: torch.Tensor, copies: int) -> torch.Tensor:
    """``(S, B, d)`` -> ``(S * copies, B, d)``, seed-major, to feed a ``copies``-member-per-seed MLP."""
    return x.repeat_interleave(copies, dim=0) if copies > 1 else x


def seed_generators(seeds: Sequence[int], salt: int, device: str | torch.device = "cpu") -> list[torch.Generator]:
    """One generator per seed; ``salt`` separates streams (initialisation vs dropout)."""
    return [torch.Generator(device=device).manual_seed(int(s) * 1_000_003 + salt) for s in seeds]
