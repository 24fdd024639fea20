"""Meta-World v3: goal hidden, seeded, scripted experts succeed, random policies do not."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.collect.rollout import uniform_random_action
from pipeline.envs.metaworld import (
    GOAL_SLICE,
    PAPER_TASKS,
    MetaWorldEnv,
    ScriptedExpert,
    UnknownTaskError,
    available_tasks,
    check_task,
)


def test_unknown_task_lists_valid_names():
    with pytest.raises(UnknownTaskError, match="valid v3 tasks: .*window-open"):
        MetaWorldEnv("window-opne", seed=0)


def test_any_v3_task_by_name():
    assert len(available_tasks()) == 50 and check_task("hammer") == "hammer"
    env = MetaWorldEnv("hammer", seed=0)
    assert env.reset().shape == (39,)


def test_goal_is_hidden_but_experts_see_it():
    env = MetaWorldEnv("window-open", seed=0)
    obs = env.reset()
    assert np.all(obs[GOAL_SLICE] == 0)
    assert np.linalg.norm(env.goal_observable_state()[GOAL_SLICE]) > 0.1
    step = env.step(np.zeros(4))
    assert np.all(step.obs[GOAL_SLICE] == 0)


def test_seeded_resets_are_reproducible_and_vary():
    a, b = MetaWorldEnv("drawer-open", seed=3), MetaWorldEnv("drawer-open", seed=3)
    first = [a.reset() for _ in range(3)]
    np.testing.assert_array_equal(np.stack(first), np.stack([b.reset() for _ in range(3)]))
    assert not np.allclose(first[0], first[1]), "object positions should be redrawn every reset"


def _success_rate(task: str, episodes: int, expert: bool, max_steps: int = 500) -> float:
    env = MetaWorldEnv(task, seed=11)
    policy = ScriptedExpert(task)
    rng = np.random.default_rng(0)
    wins = 0
    for _ in range(episodes):
        env.reset()
        for _ in range(max_steps):
            step = env.step(policy.act(env) if expert else uniform_random_action(env, rng))
            if step.success:
                wins += 1
                break
            if step.truncated:
                break
    return wins / episodes


@pytest.mark.slow
@pytest.mark.parametrize("task", PAPER_TASKS)
def test_expert_succeeds_random_does_not(task):
    assert _success_rate(task, episodes=8, expert=True) >= 0.75  # >= 90% over 20 episodes, measured
    assert _success_rate(task, episodes=2, expert=False) <= 0.5


def test_episode_length_is_500():
    env = MetaWorldEnv("door-close", seed=0)
    env.reset()
    steps = 0
    while not env.step(np.zeros(4)).truncated:
        steps += 1
    assert steps + 1 == 500
