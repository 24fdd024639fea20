"""IPL: the implicit reward's losses against hand computations, batched seeds, and a tiny real run."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pipeline.collect.scripted import collect_scripted
from pipeline.config import IPLConfig
from pipeline.evaluate import EnvPool, evaluate_policies, uniform_random_batch_policy, torch_policy
from pipeline.labels.teacher import pair_labels
from pipeline.rl.iql import offline_data
from pipeline.runners.policy_folder import checkpoint, load_policy
from pipeline.rl.ipl import BatchedIPL, PreferencePairs, chi2_penalty, crop_segments, implicit_reward, preference_loss, train_ipl
from tests.conftest import tiny_config, tiny_params

TASK = "window-open"


def scripted(episode_length: int, probs: tuple[float, ...], per_level: int, random: int, segment_length: int, num_segments: int):
    cfg = tiny_config(target={
        "episode_length": episode_length, "segment_length": segment_length, "num_segments": num_segments,
        "scripted": {"random_action_probs": list(probs), "episodes_per_level": per_level, "random_episodes": random}})
    return collect_scripted(TASK, cfg.target, seed=0)[0]


def labelled_pairs(arrays: dict[str, np.ndarray], segment_length: int, num_pairs: int) -> PreferencePairs:
    """Scripted labels (true segment returns) on random distinct segment pairs."""
    window = arrays["segment_start"][:, None] + np.arange(segment_length)
    returns = arrays["rewards"][window].sum(-1)
    rng = np.random.default_rng(0)
    k = len(window)
    first = rng.integers(0, k, num_pairs)
    second = (first + rng.integers(1, k, num_pairs)) % k
    label = pair_labels(returns[first], returns[second])
    return PreferencePairs.from_arrays(arrays["observations"][window], arrays["actions"][window], first, second, label)


def test_implicit_reward_preference_loss_by_hand():
    q = torch.tensor([[1.0, 2.0, 0.5], [0.0, -1.0, 3.0]])  # (pair member, steps): Q of segment 1 and 2
    next_v = torch.tensor([[0.5, 1.0, 2.0], [1.0, 0.0, -2.0]])
    r = implicit_reward(q, next_v, torch.ones(2, 3), 0.9)
    # by hand: r1 = [1 - .45, 2 - .9, .5 - 1.8] sums to 0.35; r2 = [-.9, -1, 3 + 1.8] sums to 2.9
    torch.testing.assert_close(r[0], torch.tensor([0.55, 1.1, -1.3]))
    logit = 2.9 - 0.35
    for label, expected in ((1.0, math.log1p(math.exp(-logit))), (0.0, math.log1p(math.exp(logit))),
                            (0.5, 0.5 * (math.log1p(math.exp(-logit)) + math.log1p(math.exp(logit))))):
        loss = preference_loss(r[0], r[1], torch.tensor(label))
        assert loss.item() == pytest.approx(expected, rel=1e-6), label
    # a terminal transition (mask 0) drops gamma V(s')
    assert implicit_reward(torch.tensor(2.0), torch.tensor(5.0), torch.tensor(0.0), 0.9).item() == 2.0


def test_chi2_gradient_is_analytic():
    gen = torch.Generator().manual_seed(0)
    r1, r2 = torch.randn(3, 4, 5, generator=gen), torch.randn(3, 4, 5, generator=gen)  # (seeds, pairs, steps)
    rr = torch.randn(3, 7, generator=gen)  # (seeds, offline transitions)
    for t in (r1, r2, rr):
        t.requires_grad_(True)
    coeff, w = 3.0, 0.25
    loss = chi2_penalty(r1, r2, rr, coeff, w)
    assert loss.shape == (3,)
    loss.sum().backward()
    # d/dr of coeff * ((1-w)/2 (mean r1^2 + mean r2^2) + w mean rr^2)
    torch.testing.assert_close(r1.grad, coeff * (1 - w) * r1.detach() / 20)
    torch.testing.assert_close(r2.grad, coeff * (1 - w) * r2.detach() / 20)
    torch.testing.assert_close(rr.grad, coeff * w * 2 * rr.detach() / 7)
    expected = coeff * ((1 - w) * 0.5 * (r1.detach().square().mean((1, 2)) + r2.detach().square().mean((1, 2))) + w * rr.detach().square().mean(1))
    torch.testing.assert_close(loss.detach(), expected)


@pytest.fixture(scope="module")
def tiny():
    arrays = scripted(30, (0.0, 0.5), 1, 1, segment_length=10, num_segments=12)
    return arrays, labelled_pairs(arrays, 10, 20)


def tiny_cfg(**overrides) -> IPLConfig:
    settings = {"hidden": [32, 32], "batch_size": 16, "feedback_batch_size": 4, "segment_subsample": 6, "steps": 15}
    return tiny_config(ipl={**settings, **overrides}).ipl


def trained(arrays, pairs, seeds, cfg) -> BatchedIPL:
    torch.manual_seed(12345)  # the global stream must not matter
    model = BatchedIPL(cfg, seeds, 39, 4)
    data = offline_data(arrays, np.zeros((len(seeds), len(arrays["actions"])), np.float32), "cpu")
    train_ipl(model, data, pairs, cfg.steps, progress=False)
    return model


@pytest.mark.parametrize("dropout", [0.0, 0.1])
def test_batched_seeds_equal_lone_seeds(tiny, dropout):
    arrays, pairs = tiny
    seeds = [3, 5]
    batched = trained(arrays, pairs, seeds, tiny_cfg(dropout=dropout))
    copies = {"critic": 2, "target_critic": 2}
    for i, seed in enumerate(seeds):
        alone = trained(arrays, pairs, [seed], tiny_cfg(dropout=dropout))
        for name, value in batched.state_dict().items():
            c = copies.get(name.split(".")[0], 1)
            torch.testing.assert_close(value[i * c:(i + 1) * c], alone.state_dict()[name], rtol=1e-5, atol=1e-6, msg=f"seed {seed} {name}")
    weights = batched.state_dict()["actor.layers.0.weight"]
    assert not torch.allclose(weights[0], weights[1]), "seeds must differ"


def test_checkpoint_loads_as_a_policy(tiny):
    arrays, pairs = tiny
    model = trained(arrays, pairs, [0, 1], tiny_cfg(steps=3))
    again = load_policy(checkpoint(model, {"obs_dim": 39, "action_dim": 4}))
    obs = torch.as_tensor(np.broadcast_to(arrays["observations"][:5], (2, 5, 39)).copy())
    torch.testing.assert_close(model.act(obs), again.act(obs), rtol=0, atol=0)
    assert type(again).__name__ == "BatchedIQL" and again.cfg.hidden == (32, 32)


def test_preference_loss_falls_on_the_labels(tiny):
    """The critic learns the label set: pair accuracy of the implicit reward rises over training."""
    arrays, pairs = tiny
    cfg = tiny_cfg(steps=150, learning_rate=1e-3, chi2_coeff=0.5)
    model = BatchedIPL(cfg, [0], 39, 4)
    data = offline_data(arrays, np.zeros((1, len(arrays["actions"])), np.float32), "cpu")
    def loss_on_all_pairs():
        with torch.no_grad():
            o1, a1 = crop_segments(pairs, pairs.first[None], torch.zeros(1, len(pairs), dtype=torch.long), 10)
            o2, a2 = crop_segments(pairs, pairs.second[None], torch.zeros(1, len(pairs), dtype=torch.long), 10)
            rew = []
            for o, a in ((o1, a1), (o2, a2)):
                q = model.critic(torch.cat([o[:, :, :-1], a[:, :, :-1]], -1).reshape(1, -1, 43).repeat_interleave(2, 0)).view(1, 2, len(pairs), 9)
                v = model.value(o[:, :, 1:].reshape(1, -1, 39)).view(1, 1, len(pairs), 9)
                rew.append(implicit_reward(q, v, torch.ones(()), cfg.discount))
            return preference_loss(rew[0], rew[1], pairs.label.view(1, 1, -1)).mean().item()

    before = loss_on_all_pairs()
    train_ipl(model, data, pairs, cfg.steps, progress=False)
    after = loss_on_all_pairs()
    assert after < 0.7 * before, (before, after)


@pytest.mark.slow
def test_ipl_beats_random_on_window_open():
    """4 expert + 2 random 100-step episodes, scripted labels on segment pairs, 500 steps: the greedy
    policy earns clearly more task reward than a uniform random one."""
    length = 100
    arrays = scripted(length, (0.0,), 4, 2, segment_length=20, num_segments=60)
    pairs = labelled_pairs(arrays, 20, 200)
    cfg = tiny_config(ipl={"hidden": [64, 64], "batch_size": 128, "steps": 500, "learning_rate": 1e-3}).ipl
    seeds = [0, 1]
    model = BatchedIPL(cfg, seeds, 39, 4)
    data = offline_data(arrays, np.zeros((2, len(arrays["actions"])), np.float32), "cpu")
    train_ipl(model, data, pairs, cfg.steps, progress=False)
    pool = EnvPool(TASK, 4, length)
    learned = evaluate_policies(torch_policy(model.act, "cpu"), 2, 4, pool, env_seed=1000, stop_on_success=False)
    rand = evaluate_policies(uniform_random_batch_policy(4, seed=0), 2, 4, pool, env_seed=1000, stop_on_success=False)
    assert not rand.success.any()
    assert (learned.returns.mean(1) > 1.5 * rand.returns.mean()).all(), (learned.returns.mean(1), rand.returns.mean())


def test_ipl_stage_then_evaluate_unchanged(tmp_path):
    """`pearl ipl` on tiny real stores writes policy.pt and curves; `pearl evaluate --policy` loads it as is."""
    import json

    import yaml
    from typer.testing import CliRunner

    from pipeline.artifacts import read_store, target_fingerprint, write_store
    from stages.cli import app

    cfg = tiny_config()
    arrays, attrs = collect_scripted(TASK, cfg.target, seed=0)
    target = write_store(tmp_path / "target.zarr", "target", arrays, attrs)
    pairs = labelled_pairs(arrays, attrs["segment_length"], 30)
    label = pairs.label.numpy()
    labels = write_store(tmp_path / "labels.zarr", "labels", {
        "first": pairs.first.numpy(), "second": pairs.second.numpy(), "label": label, "raw_score": label, "oracle_label": label},
        {"method": "scripted", "source_task": "faucet-close", "target_task": TASK,
         "target_fingerprint": target_fingerprint(read_store(target, "target"))})
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(tiny_params(
        ipl={"hidden": [16], "steps": 4, "eval_interval": 2, "batch_size": 8, "feedback_batch_size": 2},
        eval={"episodes": 1, "curve_episodes": 1, "num_envs": 2, "episode_length": 10},
        video={"enabled": False})))
    out, curves = tmp_path / "policies" / "ipl-run", tmp_path / "curves" / "ipl-run.tsv"
    runner = CliRunner()
    result = runner.invoke(app, ["ipl", "--labels", str(labels), "--target", str(target), "--out", str(out), "--curves", str(curves),
                                 "--num-seeds", "2", "--params", str(params)])
    assert result.exit_code == 0, result.output
    assert (out / "policy.pt").is_file() and len(curves.read_text().splitlines()) == 3  # header + steps 2 and 4
    train = json.loads((out / "train.json").read_text())
    assert train["seeds"] == [0, 1] and train["num_pairs"] == 30 and train["params"]["ipl"]["steps"] == 4
    metrics = tmp_path / "eval.json"
    result = runner.invoke(app, ["evaluate", "--policy", str(out), "--out", str(metrics), "--params", str(params)])
    assert result.exit_code == 0, result.output
    assert json.loads(metrics.read_text())["seeds"] == [0, 1]
