"""Target segment pairs, shared by every label method, and the label set they produce.

Every method labels the same seeded pairs, so all label sets of a pair are comparable:

1. every candidate segment of the target store becomes a feature vector: its (obs, action) steps
   flattened to ``H * (d + a)`` numbers, raw by default (``cpa.normalise: none``, the paper's
   Algorithm 1: C = |x_i - x_j|_2 on the trajectories themselves); ``normalise: standard``
   z-scores each obs/action channel with the task's own segment statistics;
2. K-means (k = ``cpa.clusters``) groups the target segments;
3. each step draws ``N / k`` segments from every cluster (no repeats inside a step), shuffles
   them, and labels every pair j < j' of the batch; steps repeat until ``num_labels`` pairs.

A method is a function of a :class:`CPAProblemSet` (both tasks' segments, the source preferences,
the clusters and the seeded sampler) that returns a :class:`LabelSet`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.artifacts import Store, segment_steps
from pipeline.config import CPAConfig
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
    steps = segment_steps(store)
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
    target_task: str = ""  # the target env, for methods that roll it out (label-free anchors)
    source_task: str = ""  # the source task (its suite's observation layout)


def prepare(source_store: Store, target_store: Store, cfg: CPAConfig, seed: int) -> CPAProblemSet:
    """Validate the two stores, featurise, cluster, and open the seeded pair stream."""
    check_compatible(source_store, target_store)
    source, target = source_segments(source_store), target_segments(target_store)
    target_features = segment_features(target, cfg.normalise)
    assignment = cluster_segments(target_features, cfg, seed)
    sampler = PairSampler(assignment, cfg.batch_size, np.random.default_rng(seed))
    return CPAProblemSet(source, target, source_preferences(source_store),
                         segment_features(source, cfg.normalise), target_features, assignment, sampler,
                         str(target_store.attrs["task"]), str(source_store.attrs["task"]))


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


def plan_orientation(problems: CPAProblemSet, plans: np.ndarray, batches: np.ndarray) -> float:
    """Share of the source experts' plan mass (rows with an above-median win rate) that lands on
    segments of the higher-return K-means cluster; 0.5-ish is a coin flip, below it inverted."""
    win_rate = problems.prefs.sum(axis=0)
    experts = win_rate > np.median(win_rate)
    clusters = np.unique(problems.assignment)
    means = np.array([problems.target.returns[problems.assignment == c].mean() for c in clusters])
    good = problems.assignment[batches] == clusters[means.argmax()]  # (B, N)
    mass = plans[:, experts, :].sum(axis=1)  # (B, N)
    total = mass.sum()
    return float((mass * good).sum() / total) if total > 0 else float("nan")
