"""Few-shot mixtures: F_oracle scripted labels plus (total - F_oracle) CPA labels (paper: F in 0..20 of 100)."""

from __future__ import annotations

import numpy as np

from pipeline.labels.pairs import LabelingError, LabelSet

MIX_STREAM = 2  # seeds the choice of oracle pairs apart from the pair sampler and the noise


def mix_oracle(cpa: LabelSet, oracle_labels: int, seed: int) -> LabelSet:
    """Replace the labels of ``oracle_labels`` uniformly chosen CPA pairs by the scripted oracle.

    The raw score of an oracle pair becomes its oracle label; ``is_oracle`` marks those pairs.
    """
    if oracle_labels > len(cpa.label):
        raise LabelingError(
            f"labels.mixed.oracle_labels={oracle_labels} exceeds the {len(cpa.label)} labels of the set")
    rng = np.random.default_rng([seed, MIX_STREAM])
    is_oracle = np.zeros(len(cpa.label), dtype=bool)
    is_oracle[rng.choice(len(cpa.label), oracle_labels, replace=False)] = True
    cpa.label = np.where(is_oracle, cpa.oracle_label, cpa.label).astype(np.float32)
    cpa.raw_score = np.where(is_oracle, cpa.oracle_label, cpa.extra["normalised_score"])
    cpa.extra["is_oracle"] = is_oracle
    return cpa


def oracle_pairs_only(mixed: LabelSet) -> LabelSet:
    """The mixed set cut down to its oracle pairs: the few-shot baseline sees the same scripted labels.

    Per-pair arrays are subset; the per-problem solver records (plans, batch segments, diagnostics)
    describe how the pairs were drawn and are kept whole.
    """
    keep = mixed.extra["is_oracle"]
    per_pair = {name: mixed.extra[name][keep] for name in ("is_oracle", "normalised_score")}
    solver = {name: value for name, value in mixed.extra.items() if name not in per_pair}
    return LabelSet(first=mixed.first[keep], second=mixed.second[keep], label=mixed.oracle_label[keep].astype(np.float32),
                    raw_score=mixed.oracle_label[keep].astype(np.float64), oracle_label=mixed.oracle_label[keep],
                    batch=mixed.batch[keep], cross_cluster=mixed.cross_cluster[keep], extra={**per_pair, **solver})
