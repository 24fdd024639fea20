"""PT / RPT models: learning a known reward, checkpoints, batched seeds, relabelling windows."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.labels.teacher import pair_labels
from pipeline.reward.relabel import predict_rewards, window_starts
from pipeline.reward.train import PreferenceData, _Batches, architecture, held_out, segment_score, train_ensemble
from pipeline.reward.transformer import Architecture, SeedEnsemble, build_model, load_checkpoint, save_checkpoint
from pipeline.scaling import normalise
from tests.conftest import tiny_config

H = 8


def synthetic(num_segments: int, num_pairs: int, seed: int = 0) -> PreferenceData:
    """Random segments whose true per-step reward is the first observation coordinate (a level
    drawn per segment plus per-step noise, so returns are spread and near-ties are rare)."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(num_segments, H, 3)).astype(np.float32)
    obs[..., 0] = rng.uniform(-1, 1, size=(num_segments, 1)) + 0.2 * obs[..., 0]
    act = rng.normal(size=(num_segments, H, 2)).astype(np.float32)
    ret = obs[..., 0].sum(-1)
    first = rng.integers(0, num_segments, num_pairs)
    second = (first + rng.integers(1, num_segments, num_pairs)) % num_segments
    label = pair_labels(ret[first], ret[second])
    return PreferenceData(obs, act, ret, first, second, label, label)


TINY = dict(embed_dim=32, num_heads=2, pref_attn_dim=16, batch_size=128, warmup_fraction=0.05)


def configs(pt: dict, rpt: dict | None = None, semi: dict | None = None):
    """(pt, rpt, pt_semi) of the quick profile with TINY and explicit overrides."""
    cfg = tiny_config(pt={**TINY, **pt}, rpt=rpt or {}, pt_semi=semi or {})
    return cfg.pt, cfg.rpt, cfg.pt_semi


def tiny_arch(head: str) -> Architecture:
    """The quick profile's PT/RPT architecture, shrunk to 16-dim tokens, on 3-dim observations."""
    pt, rpt, _ = configs({"embed_dim": 16, "pref_attn_dim": 8})
    return architecture(head, pt, rpt, obs_dim=3, action_dim=2, segment_length=H)


@pytest.mark.slow
def test_pt_with_preference_attention_learns_a_known_reward():
    data = synthetic(300, 600)
    pt, rpt, semi = configs({"batch_size": 64, "epochs": 8, "lr": 3e-3, "dropout": 0.0, "holdout_fraction": 0.25})
    result = train_ensemble(data, "pt", pt, rpt, semi, seeds=[0], progress=False)
    assert result.ensemble.arch.head == "pt" and "pref_attn.weight" in result.ensemble.params  # layer is on
    batches = _Batches(data, [0], "cpu")
    _, accuracy = held_out(result.ensemble, batches, torch.as_tensor(result.val_idx), rpt)
    assert result.val_idx.shape[1] == 150 and accuracy.item() > 0.95


def test_checkpoint_round_trip(tmp_path):
    for head in ("pt", "rpt"):
        arch = tiny_arch(head)
        model = build_model(arch, 3).eval()
        save_checkpoint(tmp_path / f"{head}.pt", model, {"seed": 3})
        loaded, extra = load_checkpoint(tmp_path / f"{head}.pt")
        obs, act = torch.randn(4, H, 3), torch.randn(4, H, 2)
        a, b = model(obs, act), loaded(obs, act)
        assert extra == {"seed": 3} and loaded.arch == arch
        assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("kind", ["pt", "rpt", "pt_semi"])
def test_batched_seeds_equal_single_seed_training(kind):
    data = synthetic(40, 60)
    pt, rpt, semi = configs({"batch_size": 16, "epochs": 3, "lr": 1e-3, "dropout": 0.0, "holdout_fraction": 0.2},
                            rpt={"eta": 5.0}, semi={"tau": 0.51, "unlabeled_batch": 8})
    batched = train_ensemble(data, kind, pt, rpt, semi, seeds=[4, 5, 6], progress=False)
    alone = train_ensemble(data, kind, pt, rpt, semi, seeds=[5], progress=False)
    together, single = batched.ensemble.state_dict(1), alone.ensemble.state_dict(0)
    # softmax is blind to a key bias and Bradley-Terry to a reward offset, so the true gradient of
    # these biases is 0 and Adam turns round-off into +-lr steps; they change no preference, so
    # they are checked through the logits below
    dim = TINY["embed_dim"]
    blind = {"pref_attn.bias": slice(TINY["pref_attn_dim"], None), "mean_head.2.bias": slice(None),
             "blocks.0.qkv.bias": slice(dim, 2 * dim)}
    for name, value in single.items():
        keep = torch.ones_like(value, dtype=torch.bool)
        if name in blind:
            keep[blind[name]] = False
        assert torch.allclose(together[name][keep], value[keep], atol=2e-5, rtol=1e-4), name
    obs, act = torch.as_tensor(data.seg_obs), torch.as_tensor(data.seg_act)
    with torch.no_grad():
        score = [segment_score(m(obs, act), rpt) for m in (batched.ensemble.models()[1], alone.ensemble.models()[0])]
    logits = [s[1:] - s[:-1] for s in score]
    assert torch.allclose(logits[0], logits[1], atol=1e-4)
    other = batched.ensemble.state_dict(0)
    assert not torch.allclose(other["embed_state.weight"], single["embed_state.weight"])  # seeds differ
    assert np.array_equal(batched.val_idx[1], alone.val_idx[0])


@pytest.mark.parametrize("checkpoint", ["final", "best_heldout"])
def test_the_kept_checkpoint_is_the_final_or_the_lowest_held_out_epoch(checkpoint):
    """``pt.checkpoint``: the ensemble holds the last epoch's parameters, or each seed's epoch of
    lowest held-out CE; re-scoring the held-out pairs with it gives back the loss recorded then."""
    data = synthetic(40, 60)
    pt, rpt, semi = configs({"batch_size": 16, "epochs": 6, "lr": 3e-2, "dropout": 0.0, "holdout_fraction": 0.2,
                             "eval_every": 1, "checkpoint": checkpoint})
    result = train_ensemble(data, "pt", pt, rpt, semi, seeds=[0, 1, 2], progress=False)
    val_loss = np.array([record["val_loss"] for record in result.history])  # (epochs, seeds)
    expected_epoch = val_loss.argmin(0) if checkpoint == "best_heldout" else np.full(3, 5)
    assert np.array_equal(result.checkpoint_epoch, expected_epoch)
    if checkpoint == "best_heldout":
        assert (expected_epoch != 5).any()  # the case must tell the two rules apart
    loss, _ = held_out(result.ensemble, _Batches(data, [0, 1, 2], "cpu"), torch.as_tensor(result.val_idx), rpt)
    np.testing.assert_allclose(loss.numpy(), val_loss[expected_epoch, range(3)], atol=1e-4)
    np.testing.assert_allclose(result.checkpoint_val_loss, val_loss[expected_epoch, range(3)], atol=1e-4)


def test_relabel_uses_the_previous_window_of_the_same_episode():
    episode = np.repeat([0, 1], [12, 10])
    starts, offsets, lasts = window_starts(episode, H)
    assert lasts[3] == 11 and lasts[12] == 21
    assert starts[3] == 0 and offsets[3] == 3  # early step: episode's first window
    assert starts[11] == 4 and offsets[11] == 7
    assert starts[12] == 12 and offsets[12] == 0  # next episode starts fresh
    models = [build_model(tiny_arch("rpt"), s).eval() for s in (0, 1)]
    obs, act = np.random.default_rng(0).normal(size=(2, 22, 3)).astype(np.float32)[0], np.ones((22, 2), np.float32)
    rewards = predict_rewards(SeedEnsemble(models), obs, act, episode, batch=3, progress=False)
    assert rewards.shape == (2, 22)
    with torch.no_grad():
        for t in (0, 5, 7, 11, 12, 21):
            begin = episode.tolist().index(episode[t])
            lo = max(begin, t - H + 1)
            window = slice(lo, lo + H) if t - lo < H else None
            expected = models[1](torch.as_tensor(obs[None, window]), torch.as_tensor(act[None, window]))["reward"][0, t - lo]
            assert abs(rewards[1, t] - expected.item()) < 1e-5
            # causal trunk: the reward at t ignores every later step of the window
            if t - lo < H - 1:
                cut = models[1](torch.as_tensor(obs[None, lo : t + 1]), torch.as_tensor(act[None, lo : t + 1]))["reward"][0, -1]
                assert abs(cut.item() - expected.item()) < 1e-5


@pytest.mark.parametrize("head", ["pt", "rpt"])
def test_relabel_of_every_step_matches_the_full_window_model_with_two_blocks(head):
    """The last-token shortcut of later windows gives what the whole window gives at its last step,
    for both heads, with 2 blocks (only the last block is cut short)."""
    pt, rpt, _ = configs({"embed_dim": 16, "pref_attn_dim": 8, "num_layers": 2})
    arch = architecture(head, pt, rpt, obs_dim=3, action_dim=2, segment_length=H)
    models = [build_model(arch, s).eval() for s in (0, 1)]
    episode = np.repeat([0, 1, 2], [20, 5, 13])
    rng = np.random.default_rng(3)
    obs, act = rng.normal(size=(38, 3)).astype(np.float32), rng.normal(size=(38, 2)).astype(np.float32)
    rewards = predict_rewards(SeedEnsemble(models), obs, act, episode, batch=5, progress=False)
    starts, offsets, lasts = window_starts(episode, H)
    with torch.no_grad():
        for t in range(len(episode)):
            index = np.minimum(starts[t] + np.arange(H), lasts[t])
            for seed, model in enumerate(models):
                full = model(torch.as_tensor(obs[None, index]), torch.as_tensor(act[None, index]))["reward"][0, offsets[t]]
                assert abs(rewards[seed, t] - full.item()) < 1e-5, (t, seed)


def test_an_episode_shorter_than_the_window_is_relabelled_from_its_own_steps():
    """A fast demo of 3 steps (H = 8): its rewards equal the model on those 3 steps alone, and the
    next episode's steps never leak into its window."""
    episode = np.repeat([0, 1], [3, 10])
    model = build_model(tiny_arch("pt"), 0).eval()
    obs = np.random.default_rng(1).normal(size=(13, 3)).astype(np.float32)
    act = np.random.default_rng(2).normal(size=(13, 2)).astype(np.float32)
    rewards = predict_rewards(SeedEnsemble([model]), obs, act, episode, batch=4, progress=False)
    with torch.no_grad():
        alone = model(torch.as_tensor(obs[None, :3]), torch.as_tensor(act[None, :3]))["reward"][0]
    np.testing.assert_allclose(rewards[0, :3], alone.numpy(), atol=1e-5)
    changed = obs.copy()
    changed[3:] += 10.0  # the next episode
    again = predict_rewards(SeedEnsemble([model]), changed, act, episode, batch=4, progress=False)
    np.testing.assert_allclose(again[0, :3], rewards[0, :3], atol=1e-6)


def test_normalise_scales_by_episode_length_over_return_range():
    episode = np.repeat([0, 1, 2], 4)
    raw = np.stack([np.repeat([1.0, 2.0, 3.0], 4), np.repeat([0.0, 0.5, -0.5], 4)]).astype(np.float32)
    norm, scale = normalise(raw, episode)
    assert np.allclose(scale, [4 / 8, 4 / 4])
    assert np.allclose(norm, raw * scale[:, None])
    # one rule for relabelled and ground-truth rewards: equal returns are an error in both
    with pytest.raises(ValueError, match="same return"):
        normalise(np.ones((1, 12), np.float32), episode)
    from pipeline.rl.iql import ground_truth_rewards

    np.testing.assert_array_equal(ground_truth_rewards(raw[0], episode, normalise=True), norm[0])


def test_keep_masks_are_scaled_keep_draws_with_the_asked_rate_in_every_16_bit_lane():
    from pipeline.reward.transformer import keep_mask

    shape = (1001, 401)  # 401401 draws: not a multiple of 4, so the last 64-bit word is used in part
    mask = keep_mask(shape, 0.9, torch.Generator().manual_seed(0))
    assert mask.shape == shape and mask.dtype == torch.float32
    values = mask.unique()
    assert len(values) == 2 and values[0] == 0 and values[1].item() == pytest.approx(1 / 0.9)
    whole_words = mask.numel() // 4 * 4
    lanes = (mask.reshape(-1)[:whole_words].view(-1, 4) > 0).float().mean(0)  # each 64-bit draw's four lanes
    assert torch.allclose(lanes, torch.full((4,), 0.9), atol=0.003), lanes  # 3.2 sd of a lane's 100350 draws
    assert torch.equal(mask, keep_mask(shape, 0.9, torch.Generator().manual_seed(0)))
    assert not torch.equal(mask, keep_mask(shape, 0.9, torch.Generator().manual_seed(1)))
    assert keep_mask((64,), 1.0, torch.Generator().manual_seed(0)).eq(1.0).all()
    with pytest.raises(ValueError, match="outside"):
        keep_mask((64,), 0.0, torch.Generator())


def test_the_causal_bias_lets_each_token_see_itself_and_earlier_tokens_only():
    from pipeline.reward.transformer import causal_bias

    bias = causal_bias(4, torch.device("cpu"))
    assert torch.equal(torch.isfinite(bias), torch.ones(4, 4, dtype=torch.bool).tril())
    assert bias[torch.isfinite(bias)].eq(0).all()


def test_retaining_freed_memory_takes_on_glibc():
    import platform

    from pipeline.malloc import retain_freed_memory

    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        pytest.skip("mallopt is glibc's")
    assert retain_freed_memory()  # mallopt returns 0 for a parameter or value it rejects
