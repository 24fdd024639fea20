"""Episode rollouts shared by the collectors."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from pipeline.envs.metaworld import MetaWorldEnv


class Policy(Protocol):
    def __call__(self, env: MetaWorldEnv, rng: np.random.Generator) -> np.ndarray: ...


@dataclass
class Episode:
    observations: np.ndarray  # (T, d), the observation each action was taken in
    actions: np.ndarray  # (T, a)
    rewards: np.ndarray  # (T,)
    success: np.ndarray  # (T,) the task's success flag after each step
    truncated: bool

    def __len__(self) -> int:
        return len(self.actions)


def run_episode(env: MetaWorldEnv, policy: Policy, rng: np.random.Generator, max_steps: int) -> Episode:
    obs = env.reset()
    observations, actions, rewards, success = [], [], [], []
    truncated = False
    for _ in range(max_steps):
        action = policy(env, rng)
        step = env.step(action)
        observations.append(obs)
        actions.append(np.clip(action, -1.0, 1.0))
        rewards.append(step.reward)
        success.append(step.success)
        obs = step.obs
        if step.truncated:
            truncated = True
            break
    return Episode(
        observations=np.asarray(observations, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32),
        rewards=np.asarray(rewards, dtype=np.float32),
        success=np.asarray(success, dtype=bool),
        truncated=truncated or len(actions) == max_steps,
    )


def uniform_random_action(env: MetaWorldEnv, rng: np.random.Generator) -> np.ndarray:
    """One uniform random action for one env: the policy of the random episodes in the datasets."""
    return rng.uniform(-1.0, 1.0, env.action_dim).astype(np.float32)


def scripted_expert(task: str):
    """The task's scripted expert (``act(env) -> action``), from its suite: Meta-World's or one built on it."""
    from pipeline.suites import suite_for

    return suite_for(task).expert(task)


def expert_policy(task: str) -> Policy:
    expert = scripted_expert(task)
    return lambda env, rng: expert.act(env)


def corrupted_expert(task: str, random_prob: float, hold: int, noise_std: float) -> Policy:
    """The expert whose action is replaced, with probability ``random_prob`` per decision, by a
    uniform random action held for ``hold`` steps; Gaussian noise on the rest."""
    expert = scripted_expert(task)
    state = {"left": 0, "action": None}

    def act(env: MetaWorldEnv, rng: np.random.Generator) -> np.ndarray:
        if state["left"] == 0 and rng.random() < random_prob:
            state["left"], state["action"] = hold, rng.uniform(-1.0, 1.0, env.action_dim)
        if state["left"] > 0:
            state["left"] -= 1
            return state["action"].astype(np.float32)
        action = expert.act(env)
        if noise_std > 0:
            action = action + rng.normal(0.0, noise_std, action.shape)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    return act


def episode_success(episode: Episode) -> bool:
    """Success = the task's success flag at any step of the episode."""
    return bool(episode.success.any())


Callback = Callable[[int], None]
