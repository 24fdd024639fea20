"""The mathematics of cpa_rank and random_prior on small hand-checked cases, and the registry."""

from __future__ import annotations

from typing import get_args

import numpy as np
import pytest

from pipeline.config import LabelMethod
from pipeline.labels import registry
from pipeline.labels.anchors import labels_from_scores, novelty_scores
from pipeline.labels.cpa import transfer_scores
from pipeline.labels.gw import GWSettings, entropic_gw_batch, scale_costs
from pipeline.labels.pairs import CPAProblemSet, LabelingError, Segments, pairwise_cost
from pipeline.labels.rank import (aggregate, anchored_gw_scores, anchored_problems, descriptor_preference, fuse_ranks,
                                  plan_scores, proximity_prior_labels, shared_features, shared_layouts, source_win_rate)

SETTINGS = GWSettings(epsilon=0.05, max_iter=200, tol=1e-9, sinkhorn_max_iter=2000, sinkhorn_tol=1e-6, marginal_tol=1e-3)


def source_problem():
    """Two tight experts (0, 1) preferred over two spread random segments (2, 3)."""
    features = np.array([[0.0, 0.0], [0.3, 0.0], [6.0, -3.0], [6.0, 3.0]])
    prefs = np.full((4, 4), 0.5)  # prefs[i, i'] = P(i' preferred over i)
    prefs[np.ix_([2, 3], [0, 1])] = 1.0
    prefs[np.ix_([0, 1], [2, 3])] = 0.0
    np.fill_diagonal(prefs, 0.0)
    return features, prefs


def target_problem():
    """The tighter target cluster is the WORSE one (near the random anchors), the better one spread."""
    good = np.array([[40.0, 0.0], [40.0, 6.0], [46.0, 0.0], [46.0, 6.0]])
    bad = np.array([[0.0, 0.0], [0.4, 0.0], [0.0, 0.4], [0.4, 0.4]])
    anchors = np.array([[0.2, 0.2], [0.1, 0.3], [0.3, 0.1], [0.2, 0.0]])
    return np.concatenate([good, bad]), anchors  # segments 0-3 good, 4-7 bad


def test_source_win_rate():
    _, prefs = source_problem()
    np.testing.assert_allclose(source_win_rate(prefs), [5 / 6, 5 / 6, 1 / 6, 1 / 6])  # ties count 0.5


def test_plain_gw_inverts_when_the_worse_cluster_is_tighter():
    """The failure the anchors fix: CPA sends the tight source experts to the tight (worse) cluster."""
    source, prefs = source_problem()
    target, _ = target_problem()
    cs = scale_costs(pairwise_cost(source, source, "euclidean")[None])
    ct = scale_costs(pairwise_cost(target, target, "euclidean")[None])
    plan = entropic_gw_batch(cs, ct, SETTINGS).plans
    z = transfer_scores(plan, prefs)[0]  # z[j, j'] = P(j' preferred over j)
    assert z[0, 4] > z[4, 0]  # Eq. 6 judges the bad segment 4 better than the good segment 0: inverted


def test_anchors_orient_the_plan():
    source, prefs = source_problem()
    target, anchors = target_problem()
    problems = np.arange(8)[None, :]
    scores, plans = anchored_gw_scores(source, source_win_rate(prefs), target, anchors, problems,
                                       np.arange(4)[None, :], "euclidean", 0.5, SETTINGS)
    assert plans.shape == (1, 4, 12)
    assert scores[0, :4].min() > scores[0, 4:].max()  # every good segment above every bad one


def test_plan_scores_are_plan_weighted_values():
    plans = np.array([[[0.25, 0.0, 0.0], [0.0, 0.25, 0.25], [0.25, 0.0, 0.0]]])  # (1, M=3, 3 columns)
    value = np.array([1.0, 0.0, 0.5])
    np.testing.assert_allclose(plan_scores(plans, value, 2), [[0.75, 0.0]])


def test_rank_aggregation_recovers_a_known_ordering():
    """Each problem scores its members by the true quality plus noise; the mean over problems orders
    the segments, within-cluster pairs included."""
    rng = np.random.default_rng(0)
    quality = np.linspace(0.0, 1.0, 24)
    problems = anchored_problems(24, 6, 20, rng)
    assert problems.shape == (80, 6)
    assert np.bincount(problems.ravel(), minlength=24).min() == 20  # every segment in every round
    noisy = quality[problems] + rng.normal(0.0, 0.2, problems.shape)
    score = aggregate(problems, noisy, 24)
    assert np.all(np.diff(score[::4]) > 0)  # spaced segments strictly ordered
    i, j = np.triu_indices(24, k=1)
    assert np.mean(score[j] > score[i]) > 0.95


def test_fuse_ranks_and_labels():
    a, b = np.array([0.1, 0.2, 0.3]), np.array([30.0, 20.0, 10.0])
    np.testing.assert_allclose(fuse_ranks(a, b, 0.0), [0.0, 0.5, 1.0])
    np.testing.assert_allclose(fuse_ranks(a, b, 1.0), [1.0, 0.5, 0.0])
    labels = labels_from_scores(np.array([0.0, 1.0, 1.05]), np.array([0, 1, 2]), np.array([1, 2, 0]), margin=0.1)
    np.testing.assert_array_equal(labels, [1.0, 0.5, 0.0])  # 1 = second preferred, 0.5 within the margin


def test_novelty_is_distance_from_random_states():
    reference = np.zeros((50, 2)) + np.linspace(0, 1, 50)[:, None]  # random states on a short line
    near = np.full((1, 3, 2), 0.5)
    far = np.full((1, 3, 2), 10.0)
    scores = novelty_scores(np.concatenate([near, far]), reference, k=3)
    assert scores[1] > scores[0] and scores[0] < 0.1


def test_novelty_takes_the_kth_nearest_reference_state():
    reference = np.array([[0.0], [1.0], [2.0], [3.0]])
    state = np.full((1, 1, 1), -0.1)
    assert novelty_scores(state, reference, k=1)[0] == pytest.approx(0.1)  # the nearest, not the second
    assert novelty_scores(state, reference, k=2)[0] == pytest.approx(1.1)
    assert novelty_scores(state, reference, k=4)[0] == pytest.approx(3.1)
    with pytest.raises(LabelingError, match="4 reference states cannot give a 5-th nearest neighbour"):
        novelty_scores(state, reference, k=5)


def test_registry_names_the_config_schema_and_builds_every_method():
    from pipeline.config import LabelsConfig

    assert get_args(LabelMethod) == registry.names()  # the schema reads the registry
    for name, method in registry.METHODS.items():  # one params group per method, its own model
        assert LabelsConfig.model_fields[name].annotation is method.params
    with pytest.raises(ValueError, match="unknown label method 'nope'"):
        registry.get("nope")
    for method in registry.METHODS.values():
        assert callable(method.build())


def _problems_of(source_task: str, target_task: str) -> CPAProblemSet:
    seg = Segments(np.zeros((1, 2, 3)), np.zeros((1, 2, 4)), np.zeros(1))
    return CPAProblemSet(seg, seg, np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros(1, np.int64), None,
                         target_task, source_task)


def test_shared_layouts_come_from_the_suite_of_both_tasks():
    square, lift = shared_layouts(_problems_of("square-mh", "lift-mh"))  # (source, target)
    # Robomimic: object xyz first; eef after the object vector (Lift 10, Square 14) and 4 x 7 joint values
    assert (square[0], square[1]) == (slice(42, 45), slice(0, 3)) and lift[0] == slice(38, 41)
    assert shared_layouts(_problems_of("faucet-close", "window-open")) == ((slice(0, 3), slice(4, 7)),) * 2
    assert shared_layouts(_problems_of("square-mh", "window-open")) is None  # across suites: nothing shared
    assert shared_layouts(_problems_of("", "window-open")) is None


def test_hand_object_features_read_the_layout():
    obs = np.zeros((2, 3, 8))
    obs[0, :, 5:8] = [[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [6.0, 8.0, 0.0]]  # hand; the object stays at the origin 0:3
    obs[1, :, 5:8] = 1.0
    seg = Segments(obs, np.ones((2, 3, 2)), np.zeros(2))
    layout = (slice(5, 8), slice(0, 3))
    got = shared_features(seg, ("hand_object_distance", "hand_object_min_distance", "action_magnitude"), layout)
    np.testing.assert_allclose(got, [[16 / 3, 1.0, np.sqrt(2)], [np.sqrt(3), np.sqrt(3), np.sqrt(2)]])
    with pytest.raises(LabelingError, match="does not fit observations of 8 dims"):
        shared_features(seg, ("hand_speed",), (slice(7, 10), slice(0, 3)))


def test_progress_features_compare_the_segment_end_with_its_start():
    obs = np.zeros((2, 3, 6))  # hand xyz 0:3, object xyz 3:6
    obs[0, :, 3:6] = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.0, 0.0, 0.3]]  # the object rises 0.3 m
    obs[0, :, 0:3] = [[3.0, 4.0, 0.0], [9.0, 9.0, 9.0], [0.0, 0.0, 1.3]]  # the hand: 5 m from it, at the end 1 m
    obs[1, :, 0:3] = [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]  # moves away (1 m -> 2 m), object still
    seg = Segments(obs, np.zeros((2, 3, 2)), np.zeros(2))
    got = shared_features(seg, ("hand_object_approach", "object_lift"), (slice(0, 3), slice(3, 6)))
    np.testing.assert_allclose(got, [[4.0, 0.3], [-1.0, 0.0]])


def test_object_motion_features_measure_net_and_travelled_distance():
    obs = np.zeros((2, 3, 6))  # hand xyz 0:3, object xyz 3:6
    obs[0, :, 3:6] = [[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [0.0, 0.0, 0.0]]  # out 5 m and back: net 0, path 10
    obs[1, :, 3:6] = [[1.0, 1.0, 1.0], [1.0, 1.0, 1.5], [1.0, 1.0, 3.0]]  # rises 2 m in two legs
    seg = Segments(obs, np.zeros((2, 3, 2)), np.zeros(2))
    got = shared_features(seg, ("object_displacement", "object_path"), (slice(0, 3), slice(3, 6)))
    np.testing.assert_allclose(got, [[0.0, 10.0], [2.0, 2.0]])


def test_height_and_end_distance_features_read_where_the_object_and_hand_are():
    obs = np.zeros((2, 3, 6))  # hand xyz 0:3, object xyz 3:6
    obs[0, :, 3:6] = [[0.0, 0.0, 0.2], [0.0, 0.0, 0.5], [0.0, 0.0, 0.2]]  # up 0.3 m and back down
    obs[0, :, 0:3] = [[3.0, 4.0, 0.2], [0.0, 0.0, 0.5], [0.0, 0.0, 1.2]]  # ends 1 m above the object
    obs[1, :, 3:6] = [[0.0, 0.0, 1.0]] * 3  # held still at 1 m
    seg = Segments(obs, np.zeros((2, 3, 2)), np.zeros(2))
    names = ("object_height", "object_raised", "hand_object_final_distance")
    got = shared_features(seg, names, (slice(0, 3), slice(3, 6)))
    np.testing.assert_allclose(got, [[0.3, 0.1, 1.0], [1.0, 0.0, 1.0]])


def _source_pairs_by(distance: np.ndarray, closer_is_better: bool) -> tuple[np.ndarray, ...]:
    first, second = np.triu_indices(len(distance), k=1)
    better = distance[second] < distance[first] if closer_is_better else distance[second] > distance[first]
    return first, second, better.astype(np.float64)


def test_descriptor_preference_learns_the_direction_from_the_source():
    """Source: 4 segments, one descriptor (hand-object distance); the model is fitted on its pairs
    only, so the target ranking follows whichever direction the source's labels say."""
    source = np.array([[0.1], [0.3], [0.8], [1.0]])
    target = np.array([[0.9], [0.2], [0.5], [0.05]])
    score, weights = descriptor_preference(source, target, *_source_pairs_by(source[:, 0], closer_is_better=True))
    assert weights[0] < 0
    np.testing.assert_array_equal(np.argsort(-score), [3, 1, 2, 0])  # nearest target segment first
    flipped, weights = descriptor_preference(source, target, *_source_pairs_by(source[:, 0], closer_is_better=False))
    assert weights[0] > 0
    np.testing.assert_array_equal(np.argsort(-flipped), [0, 2, 1, 3])


def test_descriptor_preference_weighs_the_descriptor_that_orders_the_source():
    """Two descriptors: the source's labels follow the first; the second is noise that ties it to nothing."""
    rng = np.random.default_rng(0)
    source = np.stack([np.linspace(0.0, 1.0, 8), rng.permutation(np.linspace(0.0, 1.0, 8))], axis=1)
    score, weights = descriptor_preference(source, source, *_source_pairs_by(source[:, 0], closer_is_better=True))
    assert weights[0] < 0 and abs(weights[1]) < abs(weights[0]) / 2
    with pytest.raises(LabelingError, match="every source pair is a tie"):
        descriptor_preference(source, source, np.array([0]), np.array([1]), np.array([0.5]))


def test_a_descriptor_constant_on_the_source_gets_no_weight():
    """Meta-World's objects do not rise: object_lift is constant on its source, so the descriptor
    model leaves it out exactly (weight 0), whatever it does on the target, and the ranking is the
    one of the other descriptor alone."""
    source = np.array([[0.1, 0.0], [0.3, 0.0], [0.8, 0.0], [1.0, 0.0]])
    target = np.array([[0.9, 0.3], [0.2, -0.1], [0.5, 0.0], [0.05, 0.2]])
    pairs = _source_pairs_by(source[:, 0], closer_is_better=True)
    score, weights = descriptor_preference(source, target, *pairs)
    assert weights[1] == 0.0 and weights[0] < 0
    alone, _ = descriptor_preference(source[:, :1], target[:, :1], *pairs)
    np.testing.assert_array_equal(np.argsort(-score), np.argsort(-alone))


def test_proximity_prior_prefers_the_hand_near_the_object():
    from tests.conftest import tiny_config

    from pipeline.labels.pairs import PairSampler
    from pipeline.labels.similarity import NotApplicableError

    obs = np.zeros((4, 3, 39))  # Meta-World: hand xyz 0:3, object xyz 4:7
    obs[:, :, 0] = np.array([0.9, 0.1, 0.5, 0.3])[:, None]  # hand x; the object at the origin
    returns = np.array([0.0, 3.0, 1.0, 2.0])
    seg = Segments(obs, np.zeros((4, 3, 4)), returns)
    assignment = np.array([0, 0, 1, 1])
    sampler = PairSampler(assignment, 4, np.random.default_rng(0))
    problems = CPAProblemSet(seg, seg, np.zeros((4, 4)), np.zeros((4, 1)), np.zeros((4, 1)), assignment, sampler,
                             "window-open", "faucet-close")
    cfg = tiny_config(cpa={"batch_size": 4})
    labels = proximity_prior_labels(problems, cfg, 6)
    np.testing.assert_array_equal(labels.label, labels.oracle_label)  # nearer = higher return here
    with pytest.raises(NotApplicableError, match="hand/object layout"):
        proximity_prior_labels(_problems_of("", "window-open"), cfg, 6)


def test_too_few_segments_for_a_problem_is_a_labelling_error_naming_the_key():
    with pytest.raises(LabelingError, match=r"3 candidate segments cannot fill a problem of 4 \(labels.cpa_rank.batch_size\)"):
        anchored_problems(3, 4, 1, np.random.default_rng(0))
