"""PT+Sim: transfer a label by segment similarity alone, no optimal transport.

Definition. With the CPA features (flattened (obs, action) segments, each task z-scored with its
own statistics) and the configured cost c (``cpa.cost``), a target pair (y_j, y_j') takes the
label of the ordered source pair (x_i, x_i'), i != i', that minimises c(y_j, x_i) + c(y_j', x_i'):

    z(y_j, y_j') = z_src(i*, i'*),   (i*, i'*) = argmin_{i != i'} c(y_j, x_i) + c(y_j', x_i'),

with z_src(i', i) = 1 - z_src(i, i'); ties of the sum go to the lowest (i, i') in row-major order.
Labels are already in {0, 0.5, 1}; the raw score is the same number. The pairs are CPA's pairs.

Not applicable when the two tasks' observation (or action) sizes differ, e.g. Square (53 dims) ->
Lift (49): segments of different sizes have no distance. The paper reports "N/A" there; the label
stage writes an empty, marked label set (:class:`NotApplicableError`, :func:`not_applicable_reason`).
"""

from __future__ import annotations

import numpy as np

from pipeline.config import CPAConfig
from pipeline.labels.pairs import CPAProblemSet, LabelingError, LabelSet, assemble, batches_needed, pairwise_cost


class NotApplicableError(LabelingError):
    """The method is undefined for this pair (not a failure): the stage records a documented skip."""


def not_applicable_reason(source_attrs: dict, target_attrs: dict) -> str | None:
    """Why PT+Sim cannot compare these stores' segments, or None when it can."""
    for key in ("obs_dim", "action_dim"):
        if int(source_attrs[key]) != int(target_attrs[key]):
            return (f"similarity compares source and target segments directly, but {key} differs "
                    f"(source {source_attrs[key]}, target {target_attrs[key]})")
    return None


def similarity_labels(problems: CPAProblemSet, num_labels: int, cfg: CPAConfig) -> LabelSet:
    """Labels of the first ``num_labels`` CPA pairs by nearest source pair (see module docstring)."""
    if problems.source_features.shape[1] != problems.target_features.shape[1]:
        raise NotApplicableError(
            f"similarity compares segments across tasks: feature sizes differ (source "
            f"{problems.source_features.shape[1]}, target {problems.target_features.shape[1]}); obs_dim must match")
    batches = problems.sampler.draw(batches_needed(num_labels, cfg.batch_size))
    pairs = assemble(problems, batches, num_labels, None, np.zeros(0))
    cost = pairwise_cost(problems.target_features, problems.source_features, cfg.cost)  # (K, M)
    pairs.label = nearest_pair_labels(cost[pairs.first], cost[pairs.second], problems.prefs)
    pairs.raw_score = pairs.label.astype(np.float64)
    return pairs


def nearest_pair_labels(cost_first: np.ndarray, cost_second: np.ndarray, prefs: np.ndarray) -> np.ndarray:
    """``cost_first (P, M)``, ``cost_second (P, M)`` -> the label of each pair's closest source pair."""
    total = cost_first[:, :, None] + cost_second[:, None, :]
    count = prefs.shape[0]
    total[:, np.arange(count), np.arange(count)] = np.inf  # a segment is never paired with itself
    best = total.reshape(len(total), -1).argmin(axis=1)
    return prefs[best // count, best % count].astype(np.float32)
