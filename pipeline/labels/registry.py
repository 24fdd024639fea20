"""The label methods, in one table: dispatch, config validation, the report and the studies read it.

A method is a function ``build(problems, cfg, count) -> LabelSet`` on the shared seeded pairs of
:mod:`pipeline.labels.pairs`; ``labels.<name>`` in params.yaml is its params group. Builders are
named as ``"module:function"`` and imported only when a label set is built, so this module is
cheap to import (config validation reads it) and never imports a method's dependencies.

To add a method: write its module, add one :class:`LabelMethod` line below, and give it a params
group under ``labels:`` in the profiles (see docs/extending.md).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable, Literal

Kind = Literal["oracle", "transfer", "baseline"]


@dataclass(frozen=True)
class LabelMethod:
    name: str
    builder: str  # "module:function", the function (problems, cfg, count) -> LabelSet
    kind: Kind  # oracle: ground truth; transfer: uses the source task; baseline: anything else
    column: str  # short name in the results table, e.g. "CPA" -> "PT+CPA"
    summary: str

    def build(self) -> Callable:
        module, _, function = self.builder.partition(":")
        return getattr(importlib.import_module(module), function)


METHODS: dict[str, LabelMethod] = {m.name: m for m in (
    LabelMethod("scripted", "pipeline.labels.methods:scripted_method", "oracle", "",
                "the oracle: ground-truth segment returns"),
    LabelMethod("noisy", "pipeline.labels.methods:noisy_method", "baseline", "Noisy",
                "the oracle with a fraction of labels flipped"),
    LabelMethod("similarity", "pipeline.labels.methods:similarity_method", "baseline", "Sim",
                "PT+Sim: label of the nearest source pair, no OT"),
    LabelMethod("cpa", "pipeline.labels.methods:cpa_method", "transfer", "CPA",
                "the paper's CPA: entropic GW on raw segments, Eq. 6"),
    LabelMethod("cpa_fused", "pipeline.labels.methods:cpa_fused_method", "transfer", "CPA-fused",
                "CPA with fused GW on action features"),
    LabelMethod("mixed", "pipeline.labels.methods:mixed_method", "transfer", "CPA",
                "few-shot: a few oracle labels, the rest CPA"),
    LabelMethod("few_shot_oracle", "pipeline.labels.methods:few_shot_oracle_method", "oracle", " (oracle only)",
                "only the mixed set's oracle pairs"),
    LabelMethod("random_prior", "pipeline.labels.rank:random_prior_labels", "baseline", "RandPrior",
                "no source: further from uniform-random target rollouts is better"),
    LabelMethod("cpa_rank", "pipeline.labels.rank:cpa_rank_labels", "transfer", "CPA-rank",
                "beyond the paper: anchored fused GW, rank aggregation over problems"),
)}


def names() -> tuple[str, ...]:
    return tuple(METHODS)


def get(name: str) -> LabelMethod:
    if name not in METHODS:
        raise ValueError(f"unknown label method {name!r}; known: {', '.join(METHODS)}")
    return METHODS[name]
