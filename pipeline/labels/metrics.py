"""Label accuracy against the scripted oracle on the same pairs (the paper's CPA Acc.)."""

from __future__ import annotations

import numpy as np

from pipeline.labels.pairs import LabelSet


def _accuracy(label: np.ndarray, oracle: np.ndarray) -> float | None:
    """Share of non-tie oracle pairs labelled the same; a predicted tie (0.5) counts as wrong."""
    decided = oracle != 0.5
    return float(np.mean(label[decided] == oracle[decided])) if decided.any() else None


def label_metrics(labels: LabelSet, source_task: str, target_task: str, method: str) -> dict:
    """Everything ``dvc metrics show`` reports for one label set."""
    cross = labels.cross_cluster
    metrics = {
        "pair": f"{source_task}->{target_task}",
        "method": method,
        "num_labels": int(len(labels.label)),
        "accuracy": _accuracy(labels.label, labels.oracle_label),
        "oracle_ties": int((labels.oracle_label == 0.5).sum()),
        "predicted_ties": int((labels.label == 0.5).sum()),
        "fraction_ones": float(np.mean(labels.label == 1.0)),
        "accuracy_cross_cluster": _accuracy(labels.label[cross], labels.oracle_label[cross]),
        "accuracy_within_cluster": _accuracy(labels.label[~cross], labels.oracle_label[~cross]),
        "cross_cluster_pairs": int(cross.sum()),
        "solver_problems": 0,
        "solver_failures": 0,
        "solver_not_converged": 0,
    }
    if "problem_valid" in labels.extra:
        extra = labels.extra
        metrics["solver_problems"] = int(len(extra["problem_valid"]))
        metrics["solver_failures"] = int((~extra["problem_valid"]).sum())
        metrics["solver_not_converged"] = int((~extra["problem_converged"]).sum())
        metrics["max_marginal_error"] = float(extra["problem_marginal_error"][extra["problem_valid"]].max())
        metrics["mean_solver_iterations"] = float(extra["problem_iterations"].mean())
    if "orientation_share" in labels.extra:
        metrics["orientation_share"] = float(labels.extra["orientation_share"][0])
    if "shared_feature_count" in labels.extra:
        metrics["shared_feature_count"] = int(labels.extra["shared_feature_count"][0])
    if "is_oracle" in labels.extra:
        metrics["oracle_labels"] = int(labels.extra["is_oracle"].sum())
    return metrics
