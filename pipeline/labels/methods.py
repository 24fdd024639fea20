"""Label sets of any registered method (pipeline.labels.registry), all on the same seeded target pairs."""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.artifacts import Store
from pipeline.config import Config, to_params
from pipeline.labels import registry
from pipeline.labels.cpa import cpa_labels
from pipeline.labels.pairs import CPAProblemSet, LabelSet, PairSampler, assemble, batches_needed, check_label_count, prepare
from pipeline.labels.mix import mix_oracle, oracle_pairs_only
from pipeline.labels.noisy import flip_labels
from pipeline.labels.similarity import similarity_labels


def scripted_labels(problems: CPAProblemSet, num_labels: int, batch_size: int) -> LabelSet:
    """The oracle on CPA's pairs: 1 if the second segment's ground-truth return is higher, ties 0.5."""
    labels = assemble(problems, problems.sampler.draw(batches_needed(num_labels, batch_size)), num_labels, None, None)
    returns = problems.target.returns
    labels.raw_score = returns[labels.second] - returns[labels.first]
    return labels


def build_labels(method: str, source: Store, target: Store, cfg: Config,
                 problems: CPAProblemSet | None = None) -> tuple[LabelSet, list[dict]]:
    """The label set of ``method`` for the (source, target) stores, and the K-means cluster summary.
    ``problems`` (from :func:`prepare` with the same stores and cfg) skips the clustering; its pair
    stream is restarted, so the result is the same as without it."""
    problems = prepare(source, target, cfg.cpa, cfg.seed) if problems is None else fresh_stream(problems, cfg.seed)
    clusters = cluster_summary(problems.assignment, problems.target.returns)
    task = str(target.attrs["task"])
    key = f"labels.num_labels_by_target.{task}" if task in cfg.labels.num_labels_by_target else "labels.num_labels"
    check_label_count(problems, cfg.labels.count_for(task), key)
    return _label(method, problems, cfg, cfg.labels.count_for(task)), clusters


def fresh_stream(problems: CPAProblemSet, seed: int) -> CPAProblemSet:
    """The same problems with the pair sampler restarted at ``seed`` (what :func:`prepare` opens)."""
    sampler = PairSampler(problems.assignment, problems.sampler.batch_size, np.random.default_rng(seed))
    return dataclasses.replace(problems, sampler=sampler)


def _label(method: str, problems: CPAProblemSet, cfg: Config, count: int) -> LabelSet:
    return registry.get(method).build()(problems, cfg, count)


# ---- the built-in methods' builders (registered in pipeline.labels.registry)
def scripted_method(problems: CPAProblemSet, cfg: Config, count: int) -> LabelSet:
    return scripted_labels(problems, count, cfg.cpa.batch_size)


def noisy_method(problems: CPAProblemSet, cfg: Config, count: int) -> LabelSet:
    labels = scripted_labels(problems, count, cfg.cpa.batch_size)
    labels.label, labels.extra["flipped"] = flip_labels(labels.oracle_label, cfg.labels.noisy.flip_fraction, cfg.seed)
    return labels


def similarity_method(problems: CPAProblemSet, cfg: Config, count: int) -> LabelSet:
    return similarity_labels(problems, count, cfg.cpa)


def cpa_method(problems: CPAProblemSet, cfg: Config, count: int) -> LabelSet:
    return cpa_labels(problems, count, cfg.cpa)


def cpa_fused_method(problems: CPAProblemSet, cfg: Config, count: int) -> LabelSet:
    return cpa_labels(problems, count, cfg.cpa, cfg.labels.cpa_fused)


def mixed_method(problems: CPAProblemSet, cfg: Config, count: int) -> LabelSet:
    return mix_oracle(cpa_labels(problems, count, cfg.cpa), cfg.labels.mixed.oracle_labels, cfg.seed)


def few_shot_oracle_method(problems: CPAProblemSet, cfg: Config, count: int) -> LabelSet:
    mixed = mix_oracle(cpa_labels(problems, count, cfg.cpa), cfg.labels.few_shot_oracle.oracle_labels, cfg.seed)
    return oracle_pairs_only(mixed)


def label_params(method: str, cfg: Config) -> dict:
    """The params a label set depends on, recorded in its store (the same keys dvc.yaml lists)."""
    return {"seed": cfg.seed, "cpa": to_params(cfg.cpa), "labels": {
        "num_labels": cfg.labels.num_labels, "num_labels_by_target": dict(cfg.labels.num_labels_by_target),
        method: to_params(getattr(cfg.labels, method))}}


def cluster_summary(assignment: np.ndarray, returns: np.ndarray) -> list[dict]:
    """Size and mean segment return of every K-means cluster (which one looks like the expert)."""
    return [{"cluster": int(c), "size": int((assignment == c).sum()), "mean_return": float(returns[assignment == c].mean())}
            for c in np.unique(assignment)]
