"""Label methods built on label-free anchors (uniform-random rollouts of the target env) and on
the hand/object descriptors every task of a suite shares.

``random_prior`` (a baseline that uses no source task): score = novelty of a segment's states
w.r.t. the random rollouts' states (:func:`pipeline.labels.anchors.novelty_scores`).

``cpa_rank`` (beyond the paper), per target segment a continuous score from many small problems:

1. every round permutes the K candidate segments and cuts them into problems of N, so each
   segment appears in exactly ``appearances`` problems; each problem also holds R anchor
   segments (random rollouts of the target env);
2. fused GW between the M source segments and the N + R target ones: the GW term on intra-task
   costs (as CPA), plus a linear term that costs ``v_i`` to send source segment i to an anchor,
   where ``v_i`` is i's source win rate scaled to [0, 1]: anchors are pinned to the source's
   least-preferred segments, which fixes the orientation that plain GW leaves to chance;
   with ``shared_features`` the target columns also pay a cross-task cost: the distance between
   source and target segments on descriptors every task of a suite shares (hand-object distance,
   hand speed, action size, the object's rise, the hand's approach; the suite says where hand and
   object sit), so a target segment goes to the source rows it resembles;
3. a segment's score in a problem is the plan-weighted source win rate of the rows it receives,
   s_j = sum_i T_ij v_i / sum_i T_ij; its final score is the mean over its problems (rank
   aggregation: pairs inside one K-means cluster are ordered too, no coin flip);
4. fused by normalised ranks (``descriptor_weight``) with a preference model fitted on the source
   alone in the shared-descriptor space: Bradley-Terry (logistic, no intercept) on the source's
   labelled pairs, ``P(i' > i) = sigmoid(w . (phi_i' - phi_i))``, applied to the target segments.
   GW carries the source's judgement through each task's own geometry; this model carries it
   through the descriptors both tasks share. They err on different pairs (measured on the
   harness), so their fused ranks beat either;
5. optionally fused with the random prior by normalised ranks (``prior_weight``);
6. every shared pair is labelled by score difference, 0.5 within ``margin``.

``proximity_prior`` (a source-free baseline on the same descriptors): score = minus the mean
hand-object distance of a segment, i.e. the fixed belief "a hand near the object is better".
It shows what the source adds over the sign of the descriptor that carries most of the signal.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.stats import rankdata

from pipeline.labels.anchors import anchor_segments, labels_from_scores, novelty_scores, random_rollouts
from pipeline.labels.gw import GWSettings, entropic_gw_batch, scale_costs
from pipeline.labels.pairs import (CPAProblemSet, LabelingError, LabelSet, Segments, assemble, batches_needed,
                                   pairwise_cost, plan_orientation, segment_features)

if TYPE_CHECKING:
    from pipeline.config import Config


def source_win_rate(prefs: np.ndarray) -> np.ndarray:
    """v_i = mean over i' != i of P(i preferred over i') (prefs[i', i] = P(i preferred over i'))."""
    count = len(prefs)
    return prefs.sum(axis=0) / max(count - 1, 1)


def anchored_problems(count: int, batch: int, appearances: int, rng: np.random.Generator) -> np.ndarray:
    """Problems (B, batch) over ``count`` segments: each round is a permutation cut into problems,
    the last problem of a round topped up from the round's start, so each segment appears
    ``appearances`` times (a few twice more where count % batch != 0)."""
    if count < batch:
        raise LabelingError(f"{count} candidate segments cannot fill a problem of {batch} (labels.cpa_rank.batch_size)")
    rows = []
    for _ in range(appearances):
        order = rng.permutation(count)
        padded = np.concatenate([order, order[: (-count) % batch]])
        rows.append(padded.reshape(-1, batch))
    return np.concatenate(rows)


def plan_scores(plans: np.ndarray, value: np.ndarray, columns: int) -> np.ndarray:
    """Per problem and target column j < ``columns``: sum_i T_ij v_i / sum_i T_ij."""
    part = plans[:, :, :columns]
    mass = part.sum(axis=1)
    return (part * value[None, :, None]).sum(axis=1) / np.maximum(mass, 1e-300)


def aggregate(problems: np.ndarray, scores: np.ndarray, count: int) -> np.ndarray:
    """Mean score of each segment over the problems it appears in."""
    total, seen = np.zeros(count), np.zeros(count)
    np.add.at(total, problems.ravel(), scores.ravel())
    np.add.at(seen, problems.ravel(), 1.0)
    return total / np.maximum(seen, 1.0)


Layout = tuple[slice, slice]  # (hand xyz, object xyz) in a task's observation (Suite.hand_object_layout)


def _hand_object(segments: Segments, layout: Layout) -> np.ndarray:
    hand, obj = layout
    return np.linalg.norm(segments.observations[:, :, hand] - segments.observations[:, :, obj], axis=2)


def _hand_speed(segments: Segments, layout: Layout) -> np.ndarray:
    return np.linalg.norm(np.diff(segments.observations[:, :, layout[0]], axis=1), axis=2).mean(axis=1)


def _hand_object_approach(segments: Segments, layout: Layout) -> np.ndarray:
    distance = _hand_object(segments, layout)
    return distance[:, 0] - distance[:, -1]  # > 0: the hand closed in on the object over the segment


def _object_displacement(segments: Segments, layout: Layout) -> np.ndarray:
    position = segments.observations[:, :, layout[1]]
    return np.linalg.norm(position[:, -1] - position[:, 0], axis=1)  # how far the object moved over the segment


def _object_path(segments: Segments, layout: Layout) -> np.ndarray:
    return np.linalg.norm(np.diff(segments.observations[:, :, layout[1]], axis=1), axis=2).sum(axis=1)


def _object_z(segments: Segments, layout: Layout) -> np.ndarray:
    return segments.observations[:, :, layout[1]][:, :, 2]  # (K, H): the object's height at every step


def _object_lift(segments: Segments, layout: Layout) -> np.ndarray:
    height = _object_z(segments, layout)
    return height[:, -1] - height[:, 0]  # > 0: the object rose over the segment (pick-and-place progress)


def _object_height(segments: Segments, layout: Layout) -> np.ndarray:
    return _object_z(segments, layout).mean(axis=1)  # where the object is held, not how it moved


def _object_raised(segments: Segments, layout: Layout) -> np.ndarray:
    height = _object_z(segments, layout)
    return height.mean(axis=1) - height.min(axis=1)  # > 0: the object spent the segment above its lowest point


SHARED_FEATURES = {  # per segment, in units every task of a suite shares (metres, action units)
    "hand_object_distance": lambda seg, layout: _hand_object(seg, layout).mean(axis=1),
    "hand_object_min_distance": lambda seg, layout: _hand_object(seg, layout).min(axis=1),
    # where the segment ends up: its sign matches the teacher on every paper target, yet it costs Meta-World (README)
    "hand_object_final_distance": lambda seg, layout: _hand_object(seg, layout)[:, -1],
    "hand_speed": _hand_speed,
    "action_magnitude": lambda seg, layout: np.linalg.norm(seg.actions, axis=2).mean(axis=1),
    # progress over the segment (end minus start): they order Robomimic's demos, not Meta-World's data (README)
    "hand_object_approach": _hand_object_approach,
    "object_lift": _object_lift,
    # how far the object moved (net, and path length): no gain on either suite, not in the default (README)
    "object_displacement": _object_displacement,
    "object_path": _object_path,
    # the object's height (mean; mean above the segment's lowest): no gain on Robomimic's lift (README)
    "object_height": _object_height,
    "object_raised": _object_raised,
}


def shared_layouts(problems: CPAProblemSet) -> tuple[Layout, Layout] | None:
    """The source's and the target's hand/object layouts, where both tasks are of one suite that
    defines one (Meta-World, Robomimic); ``None`` otherwise (no shared descriptors)."""
    from pipeline.suites import suite_for

    if not problems.source_task or not problems.target_task:
        return None
    source_suite, target_suite = suite_for(problems.source_task), suite_for(problems.target_task)
    if source_suite is not target_suite:
        return None
    layouts = source_suite.hand_object_layout(problems.source_task), target_suite.hand_object_layout(problems.target_task)
    return None if None in layouts else layouts


def shared_features(segments: Segments, names: tuple[str, ...], layout: Layout) -> np.ndarray:
    """(K, F) descriptors comparable across the tasks of a suite (hand, object and action only)."""
    width = segments.observations.shape[2]
    if names and max(layout[0].stop, layout[1].stop) > width:
        raise LabelingError(f"labels.cpa_rank.shared_features {list(names)}: the hand/object layout {layout} does not "
                            f"fit observations of {width} dims")
    return np.stack([SHARED_FEATURES[n](segments, layout).astype(np.float64) for n in names], axis=1)


def pooled_zscores(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both tasks' descriptors z-scored with the statistics of the two together (one shared scale)."""
    pooled = np.concatenate([source, target])
    mean, scale = pooled.mean(axis=0), pooled.std(axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    return (source - mean) / scale, (target - mean) / scale


def feature_cost(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Cross-task cost (M, K): Euclidean distance of the features z-scored over both tasks together."""
    return pairwise_cost(*pooled_zscores(source, target), "euclidean")


def descriptor_preference(source: np.ndarray, target: np.ndarray, first: np.ndarray, second: np.ndarray,
                          label: np.ndarray, strength: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Target scores ``(K,)`` and weights ``(F,)`` of a Bradley-Terry model fitted on the source's
    labelled pairs (``label`` 1 = second preferred; ties skipped) over descriptors z-scored on both
    tasks together. Each pair enters in both orders, so the fit needs no intercept and has none;
    ``strength`` is the inverse L2 penalty (the source has a handful of pairs, all separable)."""
    from sklearn.linear_model import LogisticRegression

    z_source, z_target = pooled_zscores(source, target)
    decided = label != 0.5
    if not decided.any():
        raise LabelingError("descriptor_preference: every source pair is a tie; nothing to fit "
                            "(labels.cpa_rank.descriptor_weight: 0 skips the descriptor model)")
    diff = z_source[second[decided]] - z_source[first[decided]]
    won = label[decided].astype(np.int64)
    model = LogisticRegression(fit_intercept=False, C=strength).fit(np.concatenate([diff, -diff]),
                                                                    np.concatenate([won, 1 - won]))
    weights = model.coef_[0]
    return z_target @ weights, weights


def anchored_gw_scores(source_features: np.ndarray, value: np.ndarray, target_features: np.ndarray,
                       anchor_features: np.ndarray, problems: np.ndarray, anchor_index: np.ndarray,
                       cost: str, alpha: float, settings: GWSettings,
                       cross_cost: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Plan-weighted source value of every problem's target columns (B, N) under anchored fused GW,
    and the plans (B, M, N + R). ``cross_cost`` (M, K), scaled to [0, 1], is the linear cost of
    the target columns (shared features); without it they cost nothing."""
    count, batch = problems.shape
    span = value.max() - value.min()
    pin = (value - value.min()) / span if span > 0 else np.zeros_like(value)
    features = np.concatenate([target_features[problems], anchor_features[anchor_index]], axis=1)
    cost_source = pairwise_cost(source_features, source_features, cost)
    cost_source = scale_costs(np.broadcast_to(cost_source, (count, *cost_source.shape)).copy())
    cost_target = scale_costs(pairwise_cost(features, features, cost))
    linear = np.zeros((count, len(value), features.shape[1]))
    linear[:, :, batch:] = pin[None, :, None]  # anchors cost v_i: they go to the least-preferred rows
    if cross_cost is not None:
        linear[:, :, :batch] = np.moveaxis(cross_cost[:, problems], 1, 0)
    result = entropic_gw_batch(cost_source, cost_target, settings, linear, alpha)
    return plan_scores(result.plans, value, batch), result.plans


def fuse_ranks(primary: np.ndarray, prior: np.ndarray, weight: float) -> np.ndarray:
    """(1 - w) rank(primary) + w rank(prior), ranks scaled to [0, 1]."""
    def scaled(x: np.ndarray) -> np.ndarray:
        return (rankdata(x) - 1.0) / max(len(x) - 1, 1)
    return (1.0 - weight) * scaled(primary) + weight * scaled(prior)


def _anchors(problems: CPAProblemSet, cfg: "Config", knobs) -> tuple[Segments, np.ndarray]:
    """Random-rollout anchor segments of the target env and all their states (for the novelty)."""
    obs, act = random_rollouts(problems.target_task, knobs.anchor_episodes, knobs.rollout_length, cfg.seed)
    length = problems.target.observations.shape[1]
    return anchor_segments(obs, act, length, knobs.anchor_segments, cfg.seed), obs


def _labelled(problems: CPAProblemSet, cfg: "Config", count: int, score: np.ndarray, margin: float) -> LabelSet:
    labels = assemble(problems, problems.sampler.draw(batches_needed(count, cfg.cpa.batch_size)), count, None, None)
    labels.label = labels_from_scores(score, labels.first, labels.second, margin)
    labels.raw_score = score[labels.second] - score[labels.first]
    labels.extra["segment_score"] = score
    return labels


# ---- ALGO LOGIC: the three methods' builders (registered in pipeline.labels.registry)
def proximity_prior_labels(problems: CPAProblemSet, cfg: "Config", count: int) -> LabelSet:
    layouts = shared_layouts(problems)
    if layouts is None:
        from pipeline.labels.similarity import NotApplicableError

        raise NotApplicableError(f"proximity_prior needs the hand/object layout of {problems.target_task!r}'s suite")
    score = -shared_features(problems.target, ("hand_object_distance",), layouts[1])[:, 0]
    return _labelled(problems, cfg, count, score, 0.0)


def random_prior_labels(problems: CPAProblemSet, cfg: "Config", count: int) -> LabelSet:
    knobs = cfg.labels.random_prior
    states, _ = random_rollouts(problems.target_task, knobs.anchor_episodes, knobs.rollout_length, cfg.seed)
    score = novelty_scores(problems.target.observations, states[:, :: knobs.state_stride], knobs.knn_k)
    return _labelled(problems, cfg, count, score, 0.0)


def cpa_rank_labels(problems: CPAProblemSet, cfg: "Config", count: int) -> LabelSet:
    knobs = cfg.labels.cpa_rank
    anchors, states = _anchors(problems, cfg, knobs)
    rng = np.random.default_rng(cfg.seed + 1)
    target_count = len(problems.target)
    batches = anchored_problems(target_count, knobs.batch_size, knobs.appearances, rng)
    anchor_index = np.stack([rng.choice(len(anchors), knobs.anchors_per_problem, replace=False) for _ in batches])
    value = source_win_rate(problems.prefs)
    settings = GWSettings.from_config(cfg.cpa, max_iter=knobs.max_iter, epsilon=knobs.epsilon)
    cross = None
    layouts = shared_layouts(problems)
    names = knobs.shared_features if layouts else ()  # where the suite places hand and object
    if names:
        source_desc = shared_features(problems.source, names, layouts[0])
        target_desc = shared_features(problems.target, names, layouts[1])
        cross = feature_cost(source_desc, target_desc)
        cross = cross / max(cross.max(), 1e-12)
    per_problem, plans = anchored_gw_scores(problems.source_features, value, problems.target_features,
                                            segment_features(anchors, cfg.cpa.normalise), batches, anchor_index,
                                            cfg.cpa.cost, knobs.alpha, settings, cross)
    score = aggregate(batches, per_problem, target_count)
    weights = np.zeros(len(names))
    if names and knobs.descriptor_weight > 0:
        first, second, label = _source_pairs(problems.prefs)
        descriptor, weights = descriptor_preference(source_desc, target_desc, first, second, label)
        score = fuse_ranks(score, descriptor, knobs.descriptor_weight)
    if knobs.prior_weight > 0:
        novelty = novelty_scores(problems.target.observations, states[:, :: knobs.state_stride], knobs.knn_k)
        score = fuse_ranks(score, novelty, knobs.prior_weight)
    labels = _labelled(problems, cfg, count, score, knobs.margin)
    labels.extra["orientation_share"] = np.array([plan_orientation(problems, plans[:, :, : knobs.batch_size], batches)])
    labels.extra["shared_feature_count"] = np.array([len(names)])  # 0 where the suite has no shared descriptors
    labels.extra["descriptor_weights"] = weights  # the source-fitted Bradley-Terry weights (z-scored descriptors)
    return labels


def _source_pairs(prefs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every source pair i < i' with its label P(i' preferred over i) (prefs[i, i'])."""
    first, second = np.triu_indices(len(prefs), k=1)
    return first, second, prefs[first, second]
