"""One entry point per label method, all on the same seeded target pairs (see pipeline.labels.cpa)."""

from __future__ import annotations

import numpy as np

from pipeline.artifacts import Store
from pipeline.config import Config, to_params
from pipeline.labels.cpa import CPAProblemSet, LabelSet, assemble, batches_needed, check_label_count, cpa_labels, prepare
from pipeline.labels.mix import mix_oracle, oracle_pairs_only
from pipeline.labels.noisy import flip_labels
from pipeline.labels.similarity import similarity_labels


def scripted_labels(problems: CPAProblemSet, num_labels: int, batch_size: int) -> LabelSet:
    """The oracle on CPA's pairs: 1 if the second segment's ground-truth return is higher, ties 0.5."""
    labels = assemble(problems, problems.sampler.draw(batches_needed(num_labels, batch_size)), num_labels, None, None)
    returns = problems.target.returns
    labels.raw_score = returns[labels.second] - returns[labels.first]
    return labels


def build_labels(method: str, source: Store, target: Store, cfg: Config) -> tuple[LabelSet, list[dict]]:
    """The label set of ``method`` for the (source, target) stores, and the K-means cluster summary."""
    problems = prepare(source, target, cfg.cpa, cfg.seed)
    clusters = cluster_summary(problems.assignment, problems.target.returns)
    task = str(target.attrs["task"])
    key = f"labels.num_labels_by_target.{task}" if task in cfg.labels.num_labels_by_target else "labels.num_labels"
    check_label_count(problems, cfg.labels.count_for(task), key)
    return _label(method, problems, cfg, cfg.labels.count_for(task)), clusters


def _label(method: str, problems: CPAProblemSet, cfg: Config, count: int) -> LabelSet:
    if method == "scripted":
        return scripted_labels(problems, count, cfg.cpa.batch_size)
    if method == "noisy":
        labels = scripted_labels(problems, count, cfg.cpa.batch_size)
        labels.label, labels.extra["flipped"] = flip_labels(labels.oracle_label, cfg.labels.noisy.flip_fraction, cfg.seed)
        return labels
    if method == "similarity":
        return similarity_labels(problems, count, cfg.cpa)
    if method == "cpa":
        return cpa_labels(problems, count, cfg.cpa)
    if method == "cpa_fused":
        return cpa_labels(problems, count, cfg.cpa, cfg.labels.cpa_fused)
    if method == "mixed":
        return mix_oracle(cpa_labels(problems, count, cfg.cpa), cfg.labels.mixed.oracle_labels, cfg.seed)
    if method == "few_shot_oracle":
        mixed = mix_oracle(cpa_labels(problems, count, cfg.cpa), cfg.labels.few_shot_oracle.oracle_labels, cfg.seed)
        return oracle_pairs_only(mixed)
    raise ValueError(f"unknown label method {method!r}")


def label_params(method: str, cfg: Config) -> dict:
    """The params a label set depends on, recorded in its store (the same keys dvc.yaml lists)."""
    return {"seed": cfg.seed, "cpa": to_params(cfg.cpa), "labels": {
        "num_labels": cfg.labels.num_labels, "num_labels_by_target": dict(cfg.labels.num_labels_by_target),
        method: to_params(getattr(cfg.labels, method))}}


def cluster_summary(assignment: np.ndarray, returns: np.ndarray) -> list[dict]:
    """Size and mean segment return of every K-means cluster (which one looks like the expert)."""
    return [{"cluster": int(c), "size": int((assignment == c).sum()), "mean_return": float(returns[assignment == c].mean())}
            for c in np.unique(assignment)]
