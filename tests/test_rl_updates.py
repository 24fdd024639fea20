"""The shared IQL/IPL update maths (pipeline/rl/updates.py) against hand computations."""

from __future__ import annotations

import math

import torch

from pipeline.rl.ipl import mix
from pipeline.rl.updates import advantage_weights, awr_actor_loss, expectile_loss, polyak_update, q_loss, td_target


def test_expectile_loss_weights_tau_above_and_one_minus_tau_below():
    diff = torch.tensor([2.0, -2.0, 0.0])
    torch.testing.assert_close(expectile_loss(diff, 0.7), torch.tensor([0.7 * 4, 0.3 * 4, 0.0]))


def test_advantage_weights_are_clipped_exponentials():
    weights = advantage_weights(torch.tensor([1.0, 3.0, 0.0]), torch.tensor([0.5, 0.0, 1.0]), temperature=2.0, max_weight=100.0)
    torch.testing.assert_close(weights, torch.tensor([math.e, 100.0, math.exp(-2.0)]))  # exp(6) > 100 is clipped


def test_awr_actor_loss_is_the_weighted_negative_log_likelihood():
    torch.testing.assert_close(awr_actor_loss(torch.tensor([2.0, 0.5]), torch.tensor([-1.0, 3.0])), torch.tensor([2.0, -1.5]))


def test_td_target_and_twin_q_loss():
    target = td_target(torch.tensor([[1.0, 2.0]]), torch.tensor([[1.0, 0.0]]), torch.tensor([[10.0, 10.0]]), 0.9)
    torch.testing.assert_close(target, torch.tensor([[10.0, 2.0]]))  # a terminal step (mask 0) drops gamma V(s')
    q = torch.tensor([[[9.0, 2.0], [10.0, 4.0]]])  # (S=1, twins, B=2)
    # twin 1: mean(1, 0) = 0.5; twin 2: mean(0, 4) = 2; summed over twins
    torch.testing.assert_close(q_loss(q, target), torch.tensor([2.5]))


def test_polyak_update_moves_targets_by_tau():
    target, source = [torch.zeros(3), torch.ones(2)], [torch.full((3,), 4.0), torch.full((2,), 3.0)]
    polyak_update(target, source, 0.25)
    torch.testing.assert_close(target[0], torch.full((3,), 1.0))
    torch.testing.assert_close(target[1], torch.full((2,), 1.5))
    assert torch.equal(source[0], torch.full((3,), 4.0))  # the source is untouched


def test_ipl_mix_balances_segment_halves_against_offline_transitions():
    terms = torch.tensor([[1.0, 3.0, 5.0, 7.0, 10.0, 20.0, 30.0]])  # 2 + 2 segment steps, 3 offline transitions
    # (1 - w) * (mean(1, 3) + mean(5, 7)) / 2 + w * mean(10, 20, 30), w = 0.25
    torch.testing.assert_close(mix(terms, [2, 2, 3], 0.25), torch.tensor([0.75 * 4.0 + 0.25 * 20.0]))
