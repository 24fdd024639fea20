"""The maths of the label stage: Eq. 5-6, normalisation, the batched GW solver, similarity, noise."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from pipeline.labels.cpa import matching_matrix, minmax_binarise, transfer_scores
from pipeline.labels.pairs import pairwise_cost
from pipeline.labels.gw import GWSettings, _diagnose, entropic_gw_batch, pot_gw_one_by_one, scale_costs
from pipeline.labels.mix import mix_oracle
from pipeline.labels.noisy import flip_labels
from pipeline.labels.similarity import nearest_pair_labels
from tests.conftest import tiny_config


def gw_settings(**overrides) -> GWSettings:
    """The quick profile's solver settings (params cpa) with explicit overrides."""
    return GWSettings.from_config(tiny_config().cpa, **overrides)


def source_prefs(returns: np.ndarray) -> np.ndarray:
    """Z[i, i'] = 1 if i' has the higher return (i' preferred), 0.5 on ties, zero diagonal."""
    diff = returns[None, :] - returns[:, None]
    prefs = np.where(diff > 0, 1.0, np.where(diff < 0, 0.0, 0.5))
    np.fill_diagonal(prefs, 0.0)
    return prefs


def costs_of(points: np.ndarray) -> np.ndarray:
    return scale_costs(pairwise_cost(points, points, "euclidean"))


def test_appendix_d_matching_matrix():
    plan = np.zeros((4, 4))
    plan[:, 0] = [0, 0, 0.25, 0]
    plan[:, 1] = [0, 0, 0, 0.25]
    a12 = matching_matrix(plan, 0, 1)
    expected = np.zeros((4, 4))
    expected[2, 3] = 0.0625  # (3, 4) in the paper's 1-based indices
    np.testing.assert_array_equal(a12, expected)


def test_transfer_scores_match_eq6_loops():
    rng = np.random.default_rng(0)
    plan = rng.random((1, 4, 5))
    prefs = source_prefs(rng.normal(size=4))
    scores = transfer_scores(plan, prefs)[0]
    for j in range(5):
        for jp in range(5):
            a = matching_matrix(plan[0], j, jp)
            expected = sum(a[i, ip] * prefs[i, ip] for i in range(4) for ip in range(4) if ip != i)
            assert scores[j, jp] == pytest.approx(expected, abs=1e-14)


def test_identity_plan_on_a_copy_of_the_source_reproduces_its_labels():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(1, 4, 30))
    costs = costs_of(points)
    result = entropic_gw_batch(costs, costs.copy(), gw_settings(epsilon=0.01))
    assert result.valid.all()
    np.testing.assert_array_equal(result.plans[0].argmax(axis=0), np.arange(4))  # identity-like
    prefs = source_prefs(np.array([3.0, 1.0, 2.0, 0.5]))
    first, second = np.triu_indices(4, k=1)
    raw = transfer_scores(result.plans, prefs)[0][first, second]
    _, labels = minmax_binarise(raw, 0.5)
    np.testing.assert_array_equal(labels, prefs[first, second])


def test_permuting_target_segments_permutes_the_labels():
    rng = np.random.default_rng(2)
    src, tgt = rng.normal(size=(3, 4, 20)), rng.normal(size=(3, 4, 20))
    perm = np.array([2, 0, 3, 1])
    settings = gw_settings(epsilon=0.05)
    prefs = source_prefs(np.array([2.0, 1.5, 0.2, 0.1]))
    base = entropic_gw_batch(costs_of(src), costs_of(tgt), settings)
    moved = entropic_gw_batch(costs_of(src), costs_of(tgt[:, perm]), settings)
    np.testing.assert_allclose(moved.plans, base.plans[:, :, perm], atol=1e-10)
    s_base, s_moved = transfer_scores(base.plans, prefs), transfer_scores(moved.plans, prefs)
    np.testing.assert_allclose(s_moved, s_base[:, perm][:, :, perm], atol=1e-12)


def test_binarised_labels_of_both_orders_are_complementary():
    rng = np.random.default_rng(3)
    src, tgt = rng.normal(size=(20, 4, 20)), rng.normal(size=(20, 4, 20))
    result = entropic_gw_batch(costs_of(src), costs_of(tgt), gw_settings(epsilon=0.01))
    scores = transfer_scores(result.plans, source_prefs(np.array([2.0, 1.5, 0.2, 0.1])))
    first, second = np.triu_indices(4, k=1)
    raw = np.concatenate([scores[:, first, second].ravel(), scores[:, second, first].ravel()])
    _, labels = minmax_binarise(raw, 0.5)
    forward, backward = np.split(labels, 2)
    decided = forward != 0.5
    assert decided.sum() > 0.8 * len(forward)
    np.testing.assert_array_equal(forward[decided] + backward[decided], 1.0)


def test_batched_solver_matches_one_pot_call_per_problem():
    rng = np.random.default_rng(4)
    src, tgt = rng.normal(size=(3, 4, 10)), rng.normal(size=(3, 4, 10))
    cross = scale_costs(pairwise_cost(src[..., :3], tgt[..., :3], "euclidean"))
    settings = gw_settings(epsilon=0.02)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for linear in (None, cross):
            ours = entropic_gw_batch(costs_of(src), costs_of(tgt), settings, linear, 0.5)
            pot = pot_gw_one_by_one(costs_of(src), costs_of(tgt), settings, linear, 0.5)
            assert ours.valid.all() and pot.valid.all()
            np.testing.assert_allclose(ours.plans, pot.plans, atol=5e-4)


def test_small_epsilon_underflows_pot_but_not_the_log_domain_solver():
    rng = np.random.default_rng(5)
    src, tgt = rng.normal(size=(4, 4, 10)), rng.normal(size=(4, 4, 10))
    settings = gw_settings(epsilon=5e-4)
    ours = entropic_gw_batch(costs_of(src), costs_of(tgt), settings)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        pot = pot_gw_one_by_one(costs_of(src), costs_of(tgt), settings)
    assert ours.valid.all()
    assert not pot.valid.any()  # POT's plain-domain Sinkhorn: detected, not used


def test_bad_plans_are_flagged():
    p = q = np.full(4, 0.25)
    good = np.eye(4)[None] / 4
    zero_column = good.copy()
    zero_column[0, :, 1] = 0.0
    nan = good.copy()
    nan[0, 0, 0] = np.nan
    result = _diagnose(np.concatenate([good, zero_column, nan]), np.ones(3, int), np.ones(3, bool), p, q, 1e-3)
    np.testing.assert_array_equal(result.valid, [True, False, False])
    np.testing.assert_array_equal(result.finite, [True, True, False])


def test_unscaled_costs_are_scaled_to_unit_max():
    costs = np.array([[[0.0, 40.0], [40.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])
    scaled = scale_costs(costs)
    assert scaled[0].max() == 1.0 and not scaled[1].any()


def test_minmax_binarise_and_degenerate_set():
    normalised, labels = minmax_binarise(np.array([0.0, 0.2, 0.1, 0.4]), 0.5)
    np.testing.assert_allclose(normalised, [0.0, 0.5, 0.25, 1.0])
    np.testing.assert_array_equal(labels, [0.0, 0.5, 0.0, 1.0])
    _, flat = minmax_binarise(np.full(3, 0.7), 0.5)
    np.testing.assert_array_equal(flat, 0.5)


def test_similarity_takes_the_label_of_the_nearest_source_pair():
    prefs = source_prefs(np.array([3.0, 2.0, 1.0]))
    cost_first = np.array([[0.0, 5.0, 5.0], [5.0, 5.0, 0.0]])  # pair 0 starts near source 0, pair 1 near 2
    cost_second = np.array([[5.0, 5.0, 0.0], [0.0, 5.0, 5.0]])
    labels = nearest_pair_labels(cost_first, cost_second, prefs)
    np.testing.assert_array_equal(labels, [prefs[0, 2], prefs[2, 0]])  # (0 vs 2): 0 preferred -> 0
    assert labels.tolist() == [0.0, 1.0]
    same = nearest_pair_labels(np.array([[0.0, 9.0, 9.0]]), np.array([[0.0, 9.0, 9.0]]), prefs)
    assert same[0] in (prefs[0, 1], prefs[1, 0])  # never the diagonal (a segment vs itself)


def test_flip_labels_flips_an_exact_fraction_of_the_decided_labels_and_keeps_ties():
    labels = np.array([1.0, 0.0] * 50, dtype=np.float32)
    labels[:4] = 0.5
    noisy, flipped = flip_labels(labels, 0.2, seed=0)
    assert flipped.sum() == 19  # round(0.2 * 96 decided labels)
    assert not flipped[labels == 0.5].any()  # the mask is exactly the labels that changed
    np.testing.assert_array_equal(noisy != labels, flipped)
    np.testing.assert_array_equal(noisy[flipped], 1.0 - labels[flipped])
    assert (noisy[labels == 0.5] == 0.5).all()
    again, _ = flip_labels(labels, 0.2, seed=0)
    np.testing.assert_array_equal(noisy, again)


def test_mix_oracle_replaces_exactly_f_labels():
    from pipeline.labels.pairs import LabelSet

    count = 100
    oracle = np.ones(count, dtype=np.float32)
    cpa = LabelSet(np.arange(count), np.arange(count) + 1, np.zeros(count, np.float32), np.zeros(count),
                   oracle, np.zeros(count, int), np.ones(count, bool), {"normalised_score": np.zeros(count)})
    mixed = mix_oracle(cpa, 15, seed=0)
    assert mixed.extra["is_oracle"].sum() == 15 and mixed.label.sum() == 15
    with pytest.raises(ValueError, match="oracle_labels"):
        mix_oracle(mixed, 101, seed=0)


def test_label_config_errors_name_the_key():
    from pipeline.config import ConfigError, load_params, parse_config

    params = load_params("params.yaml")
    params["cpa"]["batch_size"] = 5
    with pytest.raises(ConfigError, match="cpa"):
        parse_config(params)
    params = load_params("params.yaml")
    params["labels"]["methods"] = ["cpa", "optimal"]
    with pytest.raises(ConfigError, match="labels.methods"):
        parse_config(params)
    params = load_params("params.yaml")
    params["targets"], params["labels"]["num_labels_by_target"] = ["window-open", "sweep-into"], {"sweep-into": 1000}
    assert parse_config(params).labels.count_for("sweep-into") == 1000
