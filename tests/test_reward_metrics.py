"""The success-separation diagnostic of a reward (pipeline/reward/metrics.py) on hand-checked cases."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.reward.metrics import success_separation, with_success_separation

# episode 0 succeeds at its third step, episode 1 never does, episode 2 succeeds at its second
EPISODE_ID = np.array([0, 0, 0, 1, 1, 1, 2, 2])
SUCCESS = np.array([0, 0, 1, 0, 0, 0, 0, 1], dtype=bool)


def test_it_counts_pre_success_steps_against_failed_episode_steps_with_ties_as_half():
    rewards = np.array([3.0, 1.0, 9.0, 2.0, 1.0, 0.0, 5.0, 9.0])
    # pre-success steps 3, 1, 5 against the failed episode's 2, 1, 0: 3 + 1.5 + 3 of 9 pairs win;
    # the success steps themselves (9) count nowhere
    assert success_separation(rewards, EPISODE_ID, SUCCESS) == pytest.approx(7.5 / 9)


def test_a_reward_that_prefers_the_failing_episodes_scores_below_a_half():
    rewards = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0])
    assert success_separation(rewards, EPISODE_ID, SUCCESS) == 0.0


def test_without_both_kinds_of_episode_there_is_no_separation():
    rewards = np.arange(8.0)
    assert success_separation(rewards, EPISODE_ID, np.zeros(8, dtype=bool)) is None  # none succeeds
    assert success_separation(rewards, np.zeros(8, dtype=int), SUCCESS) is None  # one episode, and it succeeds


def test_the_ensemble_value_is_that_of_the_seeds_mean_reward_and_each_seed_gets_its_own():
    rows = np.array([[3.0, 1.0, 9.0, 2.0, 1.0, 0.0, 5.0, 9.0], [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0]])
    metrics = {"oracle_accuracy_all_pairs": 0.7, "per_seed": [{"seed": 3}, {"seed": 4}]}
    out = with_success_separation(metrics, rows, EPISODE_ID, SUCCESS)
    assert out["per_seed"] == [{"seed": 3, "success_separation": pytest.approx(7.5 / 9)}, {"seed": 4, "success_separation": 0.0}]
    assert out["success_separation"] == pytest.approx(success_separation(rows.mean(axis=0), EPISODE_ID, SUCCESS))
    assert out["oracle_accuracy_all_pairs"] == 0.7 and metrics["per_seed"] == [{"seed": 3}, {"seed": 4}]  # a copy
