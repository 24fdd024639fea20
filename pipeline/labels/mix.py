"""Few-shot mixtures: F_oracle scripted labels plus (total - F_oracle) CPA labels (paper: F in 0..20 of 100)."""

from __future__ import annotations

import numpy as np

from pipeline.labels.cpa import LabelingError, LabelSet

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
