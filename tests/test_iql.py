"""IQL on tiny real window-open datasets: batched seeds equal lone seeds, and learning beats random."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from pipeline.collect.scripted import collect_scripted
from pipeline.config import IQLConfig
from pipeline.evaluate import EnvPool, evaluate_policies, uniform_random_batch_policy, torch_policy
from pipeline.rl.iql import (
    BatchedIQL,
    ground_truth_rewards,
    offline_data,
    train_iql,
    transition_index,
)
from pipeline.runners.policy import resolve_rewards
from pipeline.runners.policy_folder import checkpoint, load_policy
from pipeline.rl.nets import EnsembleMLP, seed_generators
from tests.conftest import tiny_config

TASK = "window-open"


def dataset(episode_length: int, probs: tuple[float, ...], per_level: int, random: int) -> dict[str, np.ndarray]:
    cfg = tiny_config(target={
        "episode_length": episode_length, "segment_length": 10, "num_segments": 10,
        "scripted": {"random_action_probs": list(probs), "episodes_per_level": per_level, "random_episodes": random}})
    return collect_scripted(TASK, cfg.target, seed=0)[0]


def iql(**overrides) -> IQLConfig:
    """The quick profile's IQL settings with explicit overrides."""
    return tiny_config(iql=overrides).iql


@pytest.fixture(scope="module")
def tiny_data() -> dict[str, np.ndarray]:
    return dataset(40, (0.0, 0.5), 1, 1)


def trained(arrays, seeds, steps=25, **overrides) -> BatchedIQL:
    cfg = iql(hidden=[32, 32], batch_size=16, steps=steps, **overrides)
    torch.manual_seed(12345)  # the global stream must not matter; set it to catch accidental use
    model = BatchedIQL(cfg, seeds, 39, 4)
    rewards, _ = resolve_rewards("ground-truth", arrays, seeds, cfg)
    train_iql(model, offline_data(arrays, rewards, "cpu"), steps, progress=False)
    return model


def member(model: BatchedIQL, index: int, copies: dict[str, int]) -> dict[str, torch.Tensor]:
    """The parameters of seed ``index`` (slicing ensemble axes; twin critics hold 2 per seed)."""
    out = {}
    for name, value in model.state_dict().items():
        c = copies.get(name.split(".")[0], 1)
        out[name] = value[index * c : (index + 1) * c]
    return out


@pytest.mark.parametrize("dropout", [0.0, 0.1])
def test_batched_seeds_equal_lone_seeds(tiny_data, dropout):
    seeds = [3, 5, 8]
    batched = trained(tiny_data, seeds, dropout=dropout)
    copies = {"critic": 2, "target_critic": 2}
    for i, seed in enumerate(seeds):
        alone = trained(tiny_data, [seed], dropout=dropout)
        mine, theirs = member(batched, i, copies), member(alone, 0, copies)
        for name in mine:
            torch.testing.assert_close(mine[name], theirs[name], rtol=1e-5, atol=1e-6, msg=f"seed {seed} {name}")
    first, second = member(batched, 0, copies), member(batched, 1, copies)
    assert not torch.allclose(first["actor.layers.0.weight"], second["actor.layers.0.weight"]), "seeds must differ"


def test_bfloat16_products_round_all_layers_but_the_output():
    """``matmul_dtype: bfloat16`` runs the hidden products on rounded inputs (the forward moves by
    about bfloat16's precision, not more) and leaves the output layer and every parameter float32."""
    fp32, bf16 = EnsembleMLP(2, 1, 6, (64, 64), 3), EnsembleMLP(2, 1, 6, (64, 64), 3, compute_dtype=torch.bfloat16)
    for net in (fp32, bf16):
        net.initialise(seed_generators([1, 2], salt=1))
    assert [layer.compute_dtype for layer in bf16.layers] == [torch.bfloat16, torch.bfloat16, None]
    assert all(p.dtype == torch.float32 for p in bf16.parameters())
    x = torch.randn(2, 32, 6, generator=torch.Generator().manual_seed(0))
    want, got = fp32(x), bf16(x)
    assert got.dtype == torch.float32
    error = ((got - want).abs().max() / want.abs().max()).item()
    assert 1e-4 < error < 3e-2, error  # rounded (float32 alone agrees to ~1e-7), to bfloat16's 2^-8 per product


def test_bfloat16_iql_keeps_seeds_independent(tiny_data):
    """Rounding is per element, so a batched bfloat16 run's seed equals that seed trained alone."""
    batched = trained(tiny_data, [3, 5], matmul_dtype="bfloat16")
    alone = trained(tiny_data, [5], matmul_dtype="bfloat16")
    copies = {"critic": 2, "target_critic": 2}
    for name, value in member(alone, 0, copies).items():
        torch.testing.assert_close(member(batched, 1, copies)[name], value, rtol=1e-5, atol=1e-6, msg=name)
    fp32 = trained(tiny_data, [5], matmul_dtype="float32")
    assert not torch.equal(fp32.state_dict()["actor.layers.0.weight"], alone.state_dict()["actor.layers.0.weight"])


def test_bfloat16_on_a_cpu_without_native_support_warns(monkeypatch):
    import pipeline.rl.iql as iql_module

    monkeypatch.setattr(iql_module, "native_bfloat16", lambda device: False)
    with pytest.warns(UserWarning, match="iql.matmul_dtype: bfloat16 on a cpu without native bfloat16"):
        BatchedIQL(iql(hidden=[8], matmul_dtype="bfloat16"), [0], 39, 4)
    monkeypatch.setattr(iql_module, "native_bfloat16", lambda device: True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        BatchedIQL(iql(hidden=[8], matmul_dtype="bfloat16"), [0], 39, 4)


@pytest.mark.parametrize("native", [False, True])
def test_auto_matmul_dtype_runs_bfloat16_only_where_native(monkeypatch, native):
    """``matmul_dtype: auto`` resolves on the device (emulated bfloat16 ran 22x slower on an AVX2 CPU),
    the model keeps the dtype it ran, and its checkpoint rebuilds that same arithmetic elsewhere."""
    import pipeline.rl.iql as iql_module
    import pipeline.rl.nets as nets_module

    for module in (iql_module, nets_module):
        monkeypatch.setattr(module, "native_bfloat16", lambda device: native)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # auto never asks for emulated bfloat16
        model = BatchedIQL(iql(hidden=[8], matmul_dtype="auto"), [0], 39, 4)
    want = "bfloat16" if native else "float32"
    assert model.cfg.matmul_dtype == want
    assert model.critic.layers[0].compute_dtype == (torch.bfloat16 if native else None)
    monkeypatch.setattr(iql_module, "native_bfloat16", lambda device: True)  # no warning on rebuild
    monkeypatch.setattr(nets_module, "native_bfloat16", lambda device: not native)  # another machine
    ckpt = checkpoint(model, {"obs_dim": 39, "action_dim": 4})
    assert load_policy(ckpt).cfg.matmul_dtype == want


def test_initialisation_depends_only_on_the_seed():
    a, b = EnsembleMLP(2, 2, 5, (7,), 3), EnsembleMLP(1, 2, 5, (7,), 3)
    a.initialise(seed_generators([4, 9], salt=1))
    b.initialise(seed_generators([9], salt=1))
    torch.testing.assert_close(a.layers[0].weight[2:], b.layers[0].weight, rtol=0, atol=0)
    x = torch.randn(4, 6, 5)
    torch.testing.assert_close(a(x)[2:], b(x[2:]), rtol=1e-6, atol=1e-6)


def test_transitions_skip_episode_ends(tiny_data):
    idx = transition_index(tiny_data["episode_id"])
    assert len(idx) == len(tiny_data["episode_id"]) - 3  # 3 episodes, each loses its last step
    data = offline_data(tiny_data, np.zeros((2, len(tiny_data["actions"])), np.float32), "cpu")
    np.testing.assert_array_equal(data.next_observations[0].numpy(), tiny_data["observations"][1])


def test_reward_sources(tiny_data):
    cfg = iql()
    gt, meta = resolve_rewards("ground-truth", tiny_data, [0, 1], cfg)
    returns = np.bincount(tiny_data["episode_id"], weights=gt[0])
    assert gt.shape == (2, len(tiny_data["actions"])) and meta["normalised"]
    assert np.isclose(returns.max() - returns.min(), 40, rtol=1e-4)  # spread = episode length (IQL)
    const, _ = resolve_rewards("constant", tiny_data, [0, 1, 2], cfg)
    assert const.shape[0] == 3 and not const.any()
    with pytest.raises(ValueError, match="same return"):
        ground_truth_rewards(np.ones(6, np.float32), np.repeat([0, 1], 3), normalise=True)


def test_checkpoint_round_trip(tiny_data):
    model = trained(tiny_data, [0, 1], steps=5)
    ckpt = checkpoint(model, {"obs_dim": 39, "action_dim": 4})
    again = load_policy(ckpt)
    obs = torch.as_tensor(np.broadcast_to(tiny_data["observations"][:7], (2, 7, 39)).copy())
    torch.testing.assert_close(model.act(obs), again.act(obs), rtol=0, atol=0)


def test_seed_count_mismatch_is_an_error(tiny_data):
    model = BatchedIQL(iql(hidden=[8], steps=1), [0, 1], 39, 4)
    data = offline_data(tiny_data, np.zeros((3, len(tiny_data["actions"])), np.float32), "cpu")
    with pytest.raises(ValueError, match="3 seeds"):
        train_iql(model, data, 1, progress=False)


@pytest.mark.slow
def test_iql_beats_random_on_window_open():
    """4 expert + 2 random 100-step episodes, 500 steps: the greedy policy earns clearly more task
    reward than a uniform random one (and sometimes opens the window; random never does)."""
    length = 100
    arrays = dataset(length, (0.0,), 4, 2)
    cfg = iql(hidden=[64, 64], batch_size=128, steps=500, learning_rate=1e-3)
    seeds = [0, 1]
    rewards, _ = resolve_rewards("ground-truth", arrays, seeds, cfg)
    model = BatchedIQL(cfg, seeds, 39, 4)
    train_iql(model, offline_data(arrays, rewards, "cpu"), cfg.steps, progress=False)
    pool = EnvPool(TASK, 4, length)
    learned = evaluate_policies(torch_policy(model.act, "cpu"), 2, 4, pool, env_seed=1000, stop_on_success=False)
    rand = evaluate_policies(uniform_random_batch_policy(4, seed=0), 2, 4, pool, env_seed=1000, stop_on_success=False)
    assert not rand.success.any()
    assert (learned.returns.mean(1) > 1.5 * rand.returns.mean()).all(), (learned.returns.mean(1), rand.returns.mean())


def test_rewards_store_rows_follow_seeds(tiny_data, tmp_path):
    from pipeline.artifacts import ArtifactError, write_store

    n = len(tiny_data["actions"])
    raw = np.stack([np.full(n, 1.0), np.full(n, 2.0)]).astype(np.float32)
    arrays = {"raw": raw, "normalised": raw * 3, "scale": np.array([3.0, 3.0], np.float32), "seeds": np.array([4, 7])}
    attrs = {"model": "pt", "target_task": TASK, "labels": "scripted", "segment_length": 10}
    path = write_store(tmp_path / "rewards.zarr", "rewards", arrays, attrs)
    rewards, meta = resolve_rewards(str(path), tiny_data, [7, 4], iql(reward_models="per_seed"))
    np.testing.assert_array_equal(rewards[:, 0], [6.0, 3.0])
    assert meta["reward_model"] == "pt" and meta["reward_scale"] == [3.0, 3.0]
    with pytest.raises(ArtifactError, match=r"seeds \[5\]"):
        resolve_rewards(str(path), tiny_data, [4, 5], iql(reward_models="per_seed"))


def test_ensemble_mean_gives_every_seed_the_renormalised_mean_of_all_models(tiny_data, tmp_path):
    """Two models whose normalised rewards are the ground truth t and 3 t + 1: every IQL
    seed, including one with no model of its own, gets their mean, rescaled to a return range of L."""
    from pipeline.artifacts import write_store

    episode = tiny_data["episode_id"]
    truth = resolve_rewards("ground-truth", tiny_data, [0], iql())[0][0]
    rows = np.stack([truth, 3 * truth + 1]).astype(np.float32)  # the mean, 2 * truth + 0.5, has truth's order
    arrays = {"raw": np.zeros_like(rows), "normalised": rows, "scale": np.ones(2, np.float32), "seeds": np.array([0, 1])}
    path = write_store(tmp_path / "rewards.zarr", "rewards", arrays,
                       {"model": "pt", "target_task": TASK, "labels": "scripted", "segment_length": 10})
    rewards, meta = resolve_rewards(str(path), tiny_data, [0, 1, 9], iql(reward_models="ensemble_mean"))
    assert rewards.shape == (3, len(episode)) and (rewards == rewards[0]).all()
    np.testing.assert_allclose(rewards[0], truth + 0.25, rtol=1e-5)  # (2 t + 0.5) / 2: the range is t's again
    assert meta["reward_models"] == "ensemble_mean" and meta["ensemble_seeds"] == [0, 1]
    assert np.isclose(meta["reward_scale"][2], 0.5, rtol=1e-5)


def test_reward_cap_clips_each_row_at_its_own_quantile():
    from pipeline.scaling import cap_at_quantile

    rows = np.array([[0, 1, 2, 3, 10], [5, 4, 3, 2, 1]], np.float32)
    np.testing.assert_array_equal(cap_at_quantile(rows, 0.5), [[0, 1, 2, 2, 2], [3, 3, 3, 2, 1]])
    np.testing.assert_array_equal(cap_at_quantile(rows, 1.0), rows)  # the 100th percentile is the max: no change
    with pytest.raises(ValueError, match="reward_cap_quantile"):
        cap_at_quantile(rows, 0.0)


def test_capped_rewards_come_from_raw_and_share_the_return_range_rule(tiny_data, tmp_path):
    """With iql.reward_cap_quantile set, a stored run's raw rewards and the ground truth get the same
    cap-then-scale transform: a reward model that equals the ground truth gives equal rewards."""
    from pipeline.artifacts import write_store

    n, episode = len(tiny_data["actions"]), tiny_data["episode_id"]
    truth = tiny_data["rewards"].astype(np.float32)
    raw = np.stack([truth, 2 * truth])  # seed 1's model is the truth at twice the scale
    arrays = {"raw": raw, "normalised": np.zeros_like(raw), "scale": np.ones(2, np.float32), "seeds": np.array([0, 1])}
    path = write_store(tmp_path / "rewards.zarr", "rewards", arrays,
                       {"model": "pt", "target_task": TASK, "labels": "scripted", "segment_length": 10})
    cfg = iql(reward_cap_quantile=0.5, reward_models="per_seed")
    stored, meta = resolve_rewards(str(path), tiny_data, [0, 1], cfg)
    gt, gt_meta = resolve_rewards("ground-truth", tiny_data, [0, 1], cfg)
    np.testing.assert_allclose(stored, gt, rtol=1e-5)  # the store's zero `normalised` rows were not read
    assert meta["reward_cap_quantile"] == gt_meta["reward_cap_quantile"] == 0.5
    assert np.isclose(meta["reward_scale"][0], 2 * meta["reward_scale"][1], rtol=1e-5)
    assert np.isclose(gt[0], gt[0].max()).mean() >= 0.5 - 1 / n  # the upper half of the steps sit at the cap
    assert n == gt.shape[1] and not np.allclose(gt, resolve_rewards("ground-truth", tiny_data, [0, 1], iql())[0])


_TRAIN_AND_HASH = """
import hashlib, sys, torch
from pipeline.malloc import retain_freed_memory
from pipeline.rl.iql import BatchedIQL, OfflineData, train_iql
from tests.conftest import tiny_config
torch.set_num_threads(1)
if sys.argv[1] == "retain":
    assert retain_freed_memory()
g = torch.Generator().manual_seed(0)
n, obs, act = 2000, 39, 4
data = OfflineData(torch.rand(n, obs, generator=g), torch.rand(n, act, generator=g) * 2 - 1, torch.rand(n, obs, generator=g),
                   torch.ones(n), torch.rand(3, n, generator=g))
cfg = tiny_config(iql={"hidden": [256, 256], "batch_size": 256}).iql
model = BatchedIQL(cfg, [0, 1, 2], obs, act)
train_iql(model, data, 5, progress=False)
h = hashlib.sha256()
for _, t in sorted(model.state_dict().items()):
    h.update(t.detach().numpy().tobytes())
print(h.hexdigest())
"""


def test_keeping_freed_memory_does_not_change_what_iql_trains(repo_root):
    """The training stages' allocator setting (pipeline/malloc.py) is process-wide, so each side
    trains in its own process: the same seeds must give the same bits with and without it."""
    import platform
    import subprocess
    import sys

    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        pytest.skip("mallopt is glibc's")
    digests = [subprocess.run([sys.executable, "-c", _TRAIN_AND_HASH, mode], cwd=repo_root, check=True,
                              capture_output=True, text=True).stdout.strip() for mode in ("default", "retain")]
    assert len(digests[0]) == 64 and digests[0] == digests[1]
