"""Cross-task Preference Alignment (PEARL Section 4.1, Algorithm 1, Eq. 4-6 and 8).

Target pairs (shared by every label method, so all label sets of a pair are comparable):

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
2. K-means (k = ``clusters``) groups the target segments;
3. each step draws ``N / k`` segments from every cluster (no repeats inside a step), shuffles
   them, and labels every pair j < j' of the batch; steps repeat until ``num_labels`` pairs.

CPA labels of one batch: C_s (M x M) over the source segments, C_t (N x N) over the batch, with the
configured cost, each divided by its max; entropic GW (``pipeline.labels.gw``) gives T (M x N);
then z(j, j') = sum_i sum_{i' != i} T_ij T_i'j' z_src(i, i') with z_src(i', i) = 1 - z_src(i, i')
(Eq. 6). Raw scores of the whole set are min-max normalised and binarised at ``threshold``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.artifacts import Store
from pipeline.config import CPAConfig, FusedCPAConfig
from pipeline.labels.gw import GWResult, GWSettings, entropic_gw_batch, scale_costs
from pipeline.labels.teacher import pair_labels


class LabelingError(ValueError):
    """Source and target cannot be aligned (action spaces, segment lengths, clusters)."""


@dataclass(frozen=True)
class Segments:
    """Fixed-length segments of one task: ``observations (K, H, d)``, ``actions (K, H, a)``."""

    observations: np.ndarray
    actions: np.ndarray
    returns: np.ndarray  # (K,) ground-truth returns, only for the oracle and accuracy

    def __len__(self) -> int:
        return len(self.actions)


def source_segments(store: Store) -> Segments:
    return Segments(store["observations"], store["actions"], store["returns"].astype(np.float64))


def target_segments(store: Store) -> Segments:
    """The candidate segments ``segment_start + [0, H)`` of a target store, with summed rewards."""
    length = int(store.attrs["segment_length"])
    steps = store["segment_start"][:, None] + np.arange(length)[None, :]
    if steps.size and steps.max() >= len(store["actions"]):
        raise LabelingError(f"{store.path}: segment_start + segment_length runs past the dataset end")
    rewards = store["rewards"][steps].astype(np.float64)
    return Segments(store["observations"][steps], store["actions"][steps], rewards.sum(axis=1))


def source_preferences(store: Store) -> np.ndarray:
    """Z (M x M): Z[i, i'] = P(i' preferred over i); Z[i', i] = 1 - Z[i, i']; zero diagonal."""
    count = len(store["actions"])
    prefs = np.zeros((count, count))
    first, second, label = store["first"], store["second"], store["label"].astype(np.float64)
    prefs[first, second] = label
    prefs[second, first] = 1.0 - label
    return prefs


def check_compatible(source: Store, target: Store) -> None:
    """The method assumes one action space and one segment length; anything else is an error."""
    s_act, t_act = int(source.attrs["action_dim"]), int(target.attrs["action_dim"])
    if s_act != t_act:
        raise LabelingError(
            f"action_dim differs: source {source.path} has {s_act}, target {target.path} has {t_act}; "
            "CPA transfers preferences within one action space")
    s_len, t_len = int(source.attrs["segment_length"]), int(target.attrs["segment_length"])
    if s_len != t_len:
        raise LabelingError(
            f"segment_length differs: source {source.path} has {s_len}, target {target.path} has {t_len}; "
            "set source.segment_length and target.segment_length to the same H")
    if len(source["actions"]) < 2:
        raise LabelingError(f"{source.path}: needs at least 2 source segments")


def segment_features(segments: Segments, normalise: str) -> np.ndarray:
    """Flattened (obs, action) features ``(K, H * (d + a))``, per-channel z-scored if asked.

    ``none`` keeps the raw scales the paper's Euclidean cost sees; ``standard`` is kept as an option
    only (it equalises channels that carry no quality signal, see the module docstring).
    """
    steps = np.concatenate([segments.observations, segments.actions], axis=2).astype(np.float64)
    if normalise == "standard":
        flat = steps.reshape(-1, steps.shape[2])
        scale = flat.std(axis=0)
        steps = (steps - flat.mean(axis=0)) / np.where(scale > 1e-8, scale, 1.0)
    return steps.reshape(len(steps), -1)


def pairwise_cost(x: np.ndarray, y: np.ndarray, cost: str) -> np.ndarray:
    """Cost between rows: ``x (..., n, D)``, ``y (..., m, D)`` -> ``(..., n, m)``."""
    if cost == "cosine":
        xn = x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)
        yn = y / np.maximum(np.linalg.norm(y, axis=-1, keepdims=True), 1e-12)
        return np.clip(1.0 - xn @ np.swapaxes(yn, -1, -2), 0.0, 2.0)
    sq = (x**2).sum(-1)[..., :, None] + (y**2).sum(-1)[..., None, :] - 2.0 * x @ np.swapaxes(y, -1, -2)
    return np.sqrt(np.maximum(sq, 0.0))


def cluster_segments(features: np.ndarray, cfg: CPAConfig, seed: int) -> np.ndarray:
    """K-means cluster of every target segment; every cluster must hold N / k segments at least."""
    from sklearn.cluster import KMeans

    if len(features) < cfg.clusters:
        raise LabelingError(f"{len(features)} target segments cannot form {cfg.clusters} clusters")
    kmeans = KMeans(n_clusters=cfg.clusters, n_init=cfg.kmeans_restarts, random_state=seed)
    assignment = kmeans.fit_predict(features).astype(np.int64)
    sizes = np.bincount(assignment, minlength=cfg.clusters)
    per_cluster = cfg.batch_size // cfg.clusters
    if sizes.min() < per_cluster:
        raise LabelingError(
            f"K-means cluster sizes {sizes.tolist()}: a cluster is empty or smaller than "
            f"batch_size / clusters = {per_cluster} (too few or identical target segments?)")
    return assignment


@dataclass
class PairSampler:
    """Draws batches of N target segments, N / k per cluster; one seeded stream for every method."""

    assignment: np.ndarray
    batch_size: int
    rng: np.random.Generator
    members: list[np.ndarray] = field(init=False)

    def __post_init__(self) -> None:
        self.members = [np.flatnonzero(self.assignment == c) for c in range(self.assignment.max() + 1)]

    def distinct_pairs(self) -> int:
        """Unordered segment pairs a batch can hold: any two from different clusters, and two from one
        cluster when a batch takes two or more per cluster."""
        sizes = np.array([len(m) for m in self.members], dtype=np.int64)
        across = (sizes.sum() ** 2 - (sizes**2).sum()) // 2
        within = (sizes * (sizes - 1) // 2).sum() if self.batch_size // len(self.members) >= 2 else 0
        return int(across + within)

    def draw(self, count: int) -> np.ndarray:
        per_cluster = self.batch_size // len(self.members)
        batches = np.empty((count, self.batch_size), dtype=np.int64)
        for b in range(count):
            picked = np.concatenate([self.rng.choice(m, per_cluster, replace=False) for m in self.members])
            batches[b] = self.rng.permutation(picked)  # no cluster owns the 'first' slot
        return batches


def check_label_count(problems: "CPAProblemSet", count: int, key: str) -> None:
    """Batches are drawn independently, so more labels than distinct pairs would repeat pairs."""
    available = problems.sampler.distinct_pairs()
    if count > available:
        raise LabelingError(f"{key} = {count} exceeds the {available} distinct pairs of the target's "
                            f"{len(problems.target)} candidate segments; lower it or raise the number of segments")


def batch_pairs(batch_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions (j, j'), j < j', of the pairs labelled inside one batch."""
    first, second = np.triu_indices(batch_size, k=1)
    return first, second


def batches_needed(num_labels: int, batch_size: int) -> int:
    per_batch = batch_size * (batch_size - 1) // 2
    return -(-num_labels // per_batch)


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


@dataclass
class CPAProblemSet:
    """Everything one label set needs: the sampled batches and per-segment features."""

    source: Segments
    target: Segments
    prefs: np.ndarray  # (M, M)
    source_features: np.ndarray  # (M, D)
    target_features: np.ndarray  # (K, D)
    assignment: np.ndarray  # (K,) K-means cluster of every target segment
    sampler: PairSampler


def prepare(source_store: Store, target_store: Store, cfg: CPAConfig, seed: int) -> CPAProblemSet:
    """Validate the two stores, featurise, cluster, and open the seeded pair stream."""
    check_compatible(source_store, target_store)
    source, target = source_segments(source_store), target_segments(target_store)
    target_features = segment_features(target, cfg.normalise)
    assignment = cluster_segments(target_features, cfg, seed)
    sampler = PairSampler(assignment, cfg.batch_size, np.random.default_rng(seed))
    return CPAProblemSet(source, target, source_preferences(source_store),
                         segment_features(source, cfg.normalise), target_features, assignment, sampler)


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


@dataclass
class LabelSet:
    """A label set on target segment pairs, with what made it (arrays of the ``labels`` schema)."""

    first: np.ndarray
    second: np.ndarray
    label: np.ndarray
    raw_score: np.ndarray
    oracle_label: np.ndarray
    batch: np.ndarray  # (P,) the problem (batch) each pair came from
    cross_cluster: np.ndarray  # (P,) whether the two segments lie in different K-means clusters
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"first": self.first, "second": self.second, "label": self.label.astype(np.float32),
                "raw_score": self.raw_score.astype(np.float64), "oracle_label": self.oracle_label.astype(np.float32),
                "batch": self.batch, "cross_cluster": self.cross_cluster, **self.extra}


def pairs_of(problems: CPAProblemSet, batches: np.ndarray, num_labels: int) -> tuple[np.ndarray, ...]:
    """(first, second, batch index, position j, position j') of the first ``num_labels`` pairs."""
    pos_first, pos_second = batch_pairs(batches.shape[1])
    batch_index = np.repeat(np.arange(len(batches)), len(pos_first))[:num_labels]
    j = np.tile(pos_first, len(batches))[:num_labels]
    j_prime = np.tile(pos_second, len(batches))[:num_labels]
    return batches[batch_index, j], batches[batch_index, j_prime], batch_index, j, j_prime


def assemble(problems: CPAProblemSet, batches: np.ndarray, num_labels: int, label: np.ndarray | None,
             raw: np.ndarray | None, scores: np.ndarray | None = None) -> LabelSet:
    """A LabelSet for the first ``num_labels`` pairs of ``batches``; the oracle always alongside."""
    first, second, batch_index, j, j_prime = pairs_of(problems, batches, num_labels)
    returns = problems.target.returns
    oracle = pair_labels(returns[first], returns[second])
    if scores is not None:  # per-batch (B, N, N) scores -> per-pair raw scores
        raw = scores[batch_index, j, j_prime]
    cross = problems.assignment[first] != problems.assignment[second]
    return LabelSet(first, second, oracle if label is None else label, raw, oracle, batch_index, cross)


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
    labels.extra = {"normalised_score": normalised, "batch_segments": kept[:needed], **diagnostics}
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
