"""SAC components: the tanh-Gaussian log-density, learning on a one-step task, target updates,
critic reset and exact state round trips (what PEBBLE's checkpoints rely on)."""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from pipeline.rl.sac import SAC, Actor, Batch
from tests.conftest import tiny_config

OBS_DIM, ACTION_DIM = 3, 2
SMALL = tiny_config(sac={"hidden_dim": 32, "hidden_depth": 2, "batch_size": 64}).sac


def _bandit_batch(agent: SAC, size: int, generator: torch.Generator) -> Batch:
    """One-step task (not_done = 0): reward -(a - 0.5)^2 summed over action dims."""
    obs = torch.randn(size, OBS_DIM, generator=generator)
    action = torch.rand(size, ACTION_DIM, generator=generator) * 2 - 1
    reward = -((action - 0.5) ** 2).sum(-1, keepdim=True)
    return Batch(obs, action, reward, obs, torch.zeros(size, 1))


def test_log_prob_matches_torch_tanh_transformed_normal():
    torch.manual_seed(0)
    actor = Actor(OBS_DIM, ACTION_DIM, SMALL)
    obs = torch.randn(256, OBS_DIM)
    torch.manual_seed(1)
    action, log_prob = actor.sample(obs)
    mu, log_std = actor.distribution(obs)
    reference = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mu, log_std.exp()), [torch.distributions.TanhTransform(cache_size=1)]
    )
    # evaluate at the same pre-tanh sample: atanh loses precision near +-1, so clamp the check there
    inside = action.abs().max(-1).values < 0.999
    expected = reference.log_prob(action).sum(-1, keepdim=True)
    assert inside.sum() > 200
    torch.testing.assert_close(log_prob[inside], expected[inside], rtol=1e-3, atol=1e-3)
    assert action.abs().max() <= 1.0
    assert (log_std >= SMALL.log_std_min).all() and (log_std <= SMALL.log_std_max).all()


def test_sac_learns_a_one_step_task():
    torch.manual_seed(0)
    agent = SAC(OBS_DIM, ACTION_DIM, SMALL.model_copy(update={"init_temperature": 0.01, "actor_lr": 1e-3, "critic_lr": 1e-3}))
    generator = torch.Generator().manual_seed(0)
    before = np.abs(agent.act(np.zeros(OBS_DIM, np.float32), sample=False) - 0.5).max()
    for _ in range(1200):
        agent.update(_bandit_batch(agent, 64, generator))
    after = agent.act(np.zeros(OBS_DIM, np.float32), sample=False)
    assert np.abs(after - 0.5).max() < 0.25, f"mean action {after} did not approach 0.5 (started {before:.2f} off)"
    assert before > 0.3


def test_target_critics_update_every_second_step_with_polyak_rate():
    torch.manual_seed(0)
    agent = SAC(OBS_DIM, ACTION_DIM, SMALL)
    generator = torch.Generator().manual_seed(0)
    snapshot = lambda m: [p.detach().clone() for p in m.parameters()]  # noqa: E731
    target0 = snapshot(agent.critic_target)
    agent.update(_bandit_batch(agent, 64, generator))  # update 0: critic step, then target update
    critic1, target1 = snapshot(agent.critic), snapshot(agent.critic_target)
    for t0, c1, t1 in zip(target0, critic1, target1):
        torch.testing.assert_close(t1, t0 + SMALL.tau * (c1 - t0))
    agent.update(_bandit_batch(agent, 64, generator))  # update 1: no target update
    for t1, t2 in zip(target1, snapshot(agent.critic_target)):
        assert torch.equal(t1, t2)


def test_reset_critic_keeps_actor_and_temperature():
    torch.manual_seed(0)
    agent = SAC(OBS_DIM, ACTION_DIM, SMALL)
    generator = torch.Generator().manual_seed(0)
    for _ in range(5):
        agent.update(_bandit_batch(agent, 64, generator))
    actor = [p.detach().clone() for p in agent.actor.parameters()]
    critic = [p.detach().clone() for p in agent.critic.parameters()]
    alpha = agent.alpha.item()
    agent.reset_critic()
    assert all(torch.equal(a, b) for a, b in zip(actor, agent.actor.parameters()))
    assert not all(torch.equal(a, b) for a, b in zip(critic, agent.critic.parameters()))
    assert agent.alpha.item() == alpha
    assert all(torch.equal(a, b) for a, b in zip(agent.critic.parameters(), agent.critic_target.parameters()))
    assert math.isfinite(agent.update(_bandit_batch(agent, 64, generator))["critic_loss"])


def test_state_round_trip_continues_bit_identically():
    torch.manual_seed(0)
    agent = SAC(OBS_DIM, ACTION_DIM, SMALL)
    generator = torch.Generator().manual_seed(0)
    for _ in range(7):
        agent.update(_bandit_batch(agent, 64, generator))
    state, rng = copy.deepcopy(agent.state_dict()), torch.get_rng_state()  # state_dict holds live tensors
    batches = [_bandit_batch(agent, 64, generator) for _ in range(3)]
    original = [agent.update(b) for b in batches]

    torch.manual_seed(123)  # a fresh agent with other weights, then the saved state
    restored = SAC(OBS_DIM, ACTION_DIM, SMALL)
    restored.load_state_dict(state)
    torch.set_rng_state(rng)
    again = [restored.update(b) for b in batches]
    assert original == again
    for a, b in zip(agent.actor.parameters(), restored.actor.parameters()):
        assert torch.equal(a, b)
