"""Cross-task Preference Alignment (PEARL Section 4.1, Algorithm 1, Eq. 4-6 and 8).

Pairs and features come from :mod:`pipeline.labels.pairs` (shared by every label method). Notes on
the features:

1. every candidate segment of the target store becomes a feature vector: its (obs, action) steps
   flattened to ``H * (d + a)`` numbers, raw by default (``normalise: none``, the paper's
   Algorithm 1: C = |x_i - x_j|_2 on the trajectories themselves); ``normalise: standard``
   z-scores each obs/action channel with the task's own segment statistics. Measured on the 8
   Meta-World pairs: z-scoring blows near-constant channels (likely the pose of objects a segment never
   touches; not checked per channel) up to unit variance, so the two source experts stop being the tight pair (faucet-close expert-expert
   37.6 vs random-random 35.3; raw: 6.4 vs 12.1) and GW's orientation becomes arbitrary: mean CPA
   accuracy 52/55% standard vs 65/59% raw (seeds 0/1). Raw features make the orientation follow
   which target cluster is tighter: right on drawer-open and sweep-into (74-85%), inverted on
   door-close (31-43%), whose expert cluster is as spread as its random one;
2. K-means groups the target segments, and each GW problem holds N / k segments of every cluster.

CPA labels of one batch: C_s (M x M) over the source segments, C_t (N x N) over the batch, with the
configured cost, each divided by its max; entropic GW (``pipeline.labels.gw``) gives T (M x N);
then z(j, j') = sum_i sum_{i' != i} T_ij T_i'j' z_src(i, i') with z_src(i', i) = 1 - z_src(i, i')
(Eq. 6). Raw scores of the whole set are min-max normalised and binarised at ``threshold``.
"""

from __future__ import annotations

import numpy as np

from pipeline.config import CPAConfig
from pipeline.labels.registry import FusedCPAConfig
from pipeline.labels.gw import GWResult, GWSettings, entropic_gw_batch, scale_costs
from pipeline.labels.pairs import (CPAProblemSet, LabelingError, LabelSet, Segments, assemble, batches_needed, pairwise_cost,
                                   plan_orientation)



def transfer_scores(plans: np.ndarray, prefs: np.ndarray) -> np.ndarray:
    """Eq. 6 for every ordered target pair: ``(B, N, N)`` with entry (j, j') = z(y_j, y_j').

    z(j, j') = sum_{i != i'} A^{jj'}_{ii'} z_src(i, i'), A^{jj'} = T_.j T_.j'^T (Eq. 5).
    """
    off_diagonal = prefs * (1.0 - np.eye(len(prefs)))
    return np.einsum("bij,ik,bkl->bjl", plans, off_diagonal, plans)


def matching_matrix(plan: np.ndarray, j: int, j_prime: int) -> np.ndarray:
    """A^{jj'} = T_.j T_.j'^T (Eq. 5), for inspection and tests."""
    return np.outer(plan[:, j], plan[:, j_prime])


def minmax_binarise(raw: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Min-max normalise over the whole set, then 1 above ``threshold``, 0 below, 0.5 on it."""
    low, high = float(raw.min()), float(raw.max())
    normalised = (raw - low) / (high - low) if high > low else np.full_like(raw, 0.5)
    labels = np.where(normalised > threshold, 1.0, np.where(normalised < threshold, 0.0, 0.5))
    return normalised, labels.astype(np.float32)


def action_features(segments: Segments, names: tuple[str, ...]) -> np.ndarray:
    """Action-only descriptors ``(K, F)`` of segments, comparable across tasks (same action space)."""
    actions = segments.actions.astype(np.float64)
    centred = actions - actions.mean(axis=1, keepdims=True)
    var = (centred**2).sum(axis=1)
    lag = (centred[:, 1:] * centred[:, :-1]).sum(axis=1)
    columns = {
        "magnitude": np.linalg.norm(actions, axis=2).mean(axis=1),
        "smoothness": np.linalg.norm(np.diff(actions, axis=1), axis=2).mean(axis=1),
        "autocorrelation": np.where(var > 1e-12, lag / np.maximum(var, 1e-12), 0.0).mean(axis=1),
        "spread": actions.std(axis=1).mean(axis=1),
    }
    return np.stack([columns[n] for n in names], axis=1)


def solve_batches(problems: CPAProblemSet, batches: np.ndarray, cfg: CPAConfig,
                  fused: FusedCPAConfig | None = None) -> GWResult:
    """GW (or fused GW) plans of source vs every target batch, all problems in one solver call."""
    count = len(batches)
    cost_source = pairwise_cost(problems.source_features, problems.source_features, cfg.cost)
    cost_source = scale_costs(np.broadcast_to(cost_source, (count, *cost_source.shape)).copy())
    batch_features = problems.target_features[batches]
    cost_target = scale_costs(pairwise_cost(batch_features, batch_features, cfg.cost))
    settings = GWSettings(cfg.epsilon, cfg.max_iter, cfg.tol, cfg.sinkhorn_max_iter, cfg.sinkhorn_tol, cfg.marginal_tol)
    if fused is None:
        return entropic_gw_batch(cost_source, cost_target, settings)
    linear = scale_costs(_action_cost(problems, batches, fused.action_features))
    return entropic_gw_batch(cost_source, cost_target, settings, linear, fused.alpha)


def _action_cost(problems: CPAProblemSet, batches: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """Cross-task cost (B, M, N): Euclidean distance of action features z-scored over both tasks."""
    src, tgt = action_features(problems.source, names), action_features(problems.target, names)
    pooled = np.concatenate([src, tgt])
    mean, scale = pooled.mean(axis=0), pooled.std(axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    src, tgt = (src - mean) / scale, (tgt - mean) / scale
    return pairwise_cost(np.broadcast_to(src, (len(batches), *src.shape)), tgt[batches], "euclidean")


def cpa_labels(problems: CPAProblemSet, num_labels: int, cfg: CPAConfig,
               fused: FusedCPAConfig | None = None) -> LabelSet:
    """CPA (or CPA with fused GW) labels; rejected plans are reported and their batches redrawn."""
    needed = batches_needed(num_labels, cfg.batch_size)
    batches, results, failures = problems.sampler.draw(needed), [], 0
    kept = np.empty((0, cfg.batch_size), dtype=np.int64)
    while True:
        result = solve_batches(problems, batches, cfg, fused)
        results.append((batches, result))
        failures += int((~result.valid).sum())
        kept = np.concatenate([kept, batches[result.valid]])
        if len(kept) >= needed:
            break
        if failures > cfg.max_failure_fraction * (failures + len(kept)) and failures >= needed:
            raise LabelingError(
                f"{failures} of {failures + len(kept)} GW plans rejected (non-finite or off-marginal "
                f"beyond cpa.marginal_tol={cfg.marginal_tol}); raise cpa.epsilon or cpa.sinkhorn_max_iter")
        batches = problems.sampler.draw(needed - len(kept))
    plans, diagnostics = _collect(results, needed)
    scores = transfer_scores(plans, problems.prefs)
    labels = assemble(problems, kept[:needed], num_labels, None, None, scores)
    normalised, binary = minmax_binarise(labels.raw_score, cfg.threshold)
    labels.label = binary
    labels.extra = {"normalised_score": normalised, "batch_segments": kept[:needed], **diagnostics,
                    "orientation_share": np.array([plan_orientation(problems, plans, kept[:needed])])}
    return labels


def _collect(results: list[tuple[np.ndarray, GWResult]], needed: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Plans of the kept problems, plus diagnostics of every problem solved (rejected ones too)."""
    plans = np.concatenate([r.plans[r.valid] for _, r in results])[:needed]
    everything = {
        "problem_iterations": np.concatenate([r.iterations for _, r in results]),
        "problem_converged": np.concatenate([r.converged for _, r in results]),
        "problem_marginal_error": np.nan_to_num(np.concatenate([r.marginal_error for _, r in results]),
                                                posinf=np.finfo(np.float64).max),
        "problem_valid": np.concatenate([r.valid for _, r in results]),
    }
    return plans, {"plans": plans, **everything}
