"""The label methods, in one table: dispatch, config validation, the report and the studies read it.

A method is a function ``build(problems, cfg, count) -> LabelSet`` on the shared seeded pairs of
:mod:`pipeline.labels.pairs`; ``labels.<name>`` in params.yaml is its params group, validated by
the pydantic model its entry names (declared here, so pipeline/config.py builds ``LabelsConfig``
from this table). Builders are named as ``"module:function"`` and imported only when a label set
is built, so this module is cheap to import (config validation reads it) and never imports a
method's dependencies.

To add a method: write its module, add its params model and one :class:`LabelMethod` line below,
and give it a params group under ``labels:`` in profiles/quick.yaml (then `pearl profile quick`
rewrites params.yaml); see docs/extending.md.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable, Literal

from pydantic import Field, model_validator

from pipeline.schema import Section

Kind = Literal["oracle", "transfer", "baseline"]
ActionFeature = Literal["magnitude", "smoothness", "autocorrelation", "spread"]
SharedFeature = Literal["hand_object_distance", "hand_object_min_distance", "hand_object_final_distance", "hand_speed",
                        "action_magnitude", "hand_object_approach", "object_lift", "object_displacement", "object_path",
                        "object_height", "object_raised"]  # pipeline.labels.rank.SHARED_FEATURES


class NoKnobsConfig(Section):
    """A label method without knobs of its own (it reads only ``cpa`` and ``labels.num_labels``)."""


class FusedCPAConfig(Section):
    """cpa_fused: fused GW, the GW term plus a cross-task cost on action-only segment features."""

    alpha: float = Field(ge=0.0, le=1.0, description="weight of the GW term; 1 - alpha weights the action cost")
    action_features: tuple[ActionFeature, ...] = Field(
        min_length=1, description="per segment: mean |a|, mean |a_t+1 - a_t|, lag-1 autocorrelation, per-dim std")


class NoisyLabelsConfig(Section):
    """noisy: the scripted oracle with a fraction of labels flipped (paper: 0.1, 0.2, 0.3)."""

    flip_fraction: float = Field(ge=0.0, le=1.0)


class MixedLabelsConfig(Section):
    """mixed (few-shot): oracle_labels scripted labels, the rest CPA (paper: 0, 5, 10, 15, 20 of 100)."""

    oracle_labels: int = Field(ge=0, le=10_000_000)


class FewShotOracleConfig(Section):
    """few_shot_oracle: only the scripted labels of the mixed set's oracle pairs (PT's few-shot baseline, Fig. 4)."""

    oracle_labels: int = Field(ge=1, le=10_000_000, description="must equal labels.mixed.oracle_labels")


class RandomPriorConfig(Section):
    """random_prior: no source; segments further from uniform-random target rollouts are better."""

    anchor_episodes: int = Field(ge=1, le=10_000, description="uniform-random episodes of the target env")
    rollout_length: int = Field(ge=2, le=100_000, description="steps per random episode (>= the segment length)")
    anchor_segments: int = Field(ge=1, le=1_000_000, description="random windows cut from the rollouts")
    knn_k: int = Field(ge=1, le=1000, description="novelty = mean distance to the k-th nearest random state")
    state_stride: int = Field(ge=1, le=1000, description="every n-th random state is a reference (speed)")


class CPARankConfig(RandomPriorConfig):
    """cpa_rank: anchored fused GW with rank aggregation (pipeline/labels/rank.py)."""

    batch_size: int = Field(ge=2, le=256, description="N target segments per GW problem")
    anchors_per_problem: int = Field(ge=1, le=256, description="R random anchors added to every problem")
    appearances: int = Field(ge=1, le=100, description="problems each target segment appears in")
    alpha: float = Field(ge=0.0, le=1.0, description="weight of the GW term; 1 - alpha weights the anchor pin")
    descriptor_weight: float = Field(ge=0.0, le=1.0, description="rank-fusion weight of the source-fitted Bradley-Terry "
                                     "model on the shared descriptors (0: GW scores only; needs shared_features)")
    prior_weight: float = Field(ge=0.0, le=1.0, description="rank-fusion weight of the random prior (0: transfer only)")
    margin: float = Field(ge=0.0, le=1.0, description="score differences within it are labelled 0.5")
    max_iter: int = Field(ge=1, le=100_000, description="outer GW iterations (the other solver knobs: cpa)")
    epsilon: float = Field(gt=0.0, le=100.0, description="entropic regularisation of its GW problems")
    shared_features: tuple[SharedFeature, ...] = Field(description="cross-task linear cost on these descriptors; [] = none")

    @model_validator(mode="after")
    def _enough_anchors(self) -> "CPARankConfig":
        if self.anchors_per_problem > self.anchor_segments:
            raise ValueError(f"anchors_per_problem={self.anchors_per_problem} exceeds anchor_segments={self.anchor_segments}")
        return self



@dataclass(frozen=True)
class LabelMethod:
    name: str
    builder: str  # "module:function", the function (problems, cfg, count) -> LabelSet
    kind: Kind  # oracle: ground truth; transfer: uses the source task; baseline: anything else
    column: str  # short name in the results table, e.g. "CPA" -> "PT+CPA"; "" -> "PT"; " (x)" -> "PT (x)"
    summary: str
    params: type[Section]  # the model of its params group labels.<name>
    # "module:function" (source_attrs, target_attrs) -> reason or None, for a method undefined on some
    # pairs of one suite (the paper's "N/A"); None: defined on every such pair
    applicability: str | None = None

    def build(self) -> Callable:
        return _load(self.builder)

    def not_applicable_reason(self, source_attrs: dict, target_attrs: dict) -> str | None:
        return None if self.applicability is None else _load(self.applicability)(source_attrs, target_attrs)


def _load(name: str) -> Callable:
    module, _, function = name.partition(":")
    return getattr(importlib.import_module(module), function)


METHODS: dict[str, LabelMethod] = {m.name: m for m in (
    LabelMethod("scripted", "pipeline.labels.methods:scripted_method", "oracle", "",
                "the oracle: ground-truth segment returns", NoKnobsConfig),
    LabelMethod("noisy", "pipeline.labels.methods:noisy_method", "baseline", "Noisy",
                "the oracle with a fraction of labels flipped", NoisyLabelsConfig),
    LabelMethod("similarity", "pipeline.labels.methods:similarity_method", "baseline", "Sim",
                "PT+Sim: label of the nearest source pair, no OT", NoKnobsConfig,
                "pipeline.labels.similarity:not_applicable_reason"),
    LabelMethod("cpa", "pipeline.labels.methods:cpa_method", "transfer", "CPA",
                "the paper's CPA: entropic GW on raw segments, Eq. 6", NoKnobsConfig),
    LabelMethod("cpa_fused", "pipeline.labels.methods:cpa_fused_method", "transfer", "CPA-fused",
                "CPA with fused GW on action features", FusedCPAConfig),
    LabelMethod("mixed", "pipeline.labels.methods:mixed_method", "transfer", "CPA+oracle",
                "few-shot: a few oracle labels, the rest CPA", MixedLabelsConfig),
    LabelMethod("few_shot_oracle", "pipeline.labels.methods:few_shot_oracle_method", "oracle", " (oracle only)",
                "only the mixed set's oracle pairs", FewShotOracleConfig),
    LabelMethod("random_prior", "pipeline.labels.rank:random_prior_labels", "baseline", "RandPrior",
                "no source: further from uniform-random target rollouts is better", RandomPriorConfig),
    LabelMethod("proximity_prior", "pipeline.labels.rank:proximity_prior_labels", "baseline", "ProxPrior",
                "no source: a hand nearer the object is better (the suite's hand/object layout)", NoKnobsConfig),
    LabelMethod("cpa_rank", "pipeline.labels.rank:cpa_rank_labels", "transfer", "CPA-rank",
                "beyond the paper: anchored fused GW, rank aggregation, a source-fitted descriptor model", CPARankConfig),
)}


def names() -> tuple[str, ...]:
    return tuple(METHODS)


def get(name: str) -> LabelMethod:
    if name not in METHODS:
        raise ValueError(f"unknown label method {name!r}; known: {', '.join(METHODS)}")
    return METHODS[name]
