"""RPT loss maths, reparameterised gradients, the entropy floor and SURF pseudo-labels."""

from __future__ import annotations

import math

import pytest
import torch

from pipeline.reward.losses import preference_ce, pseudo_label_ce, rpt_loss, segment_entropy
from pipeline.reward.train import architecture
from pipeline.reward.transformer import build_model
from tests.conftest import tiny_config


def _bce(logit: float, z: float) -> float:
    p = 1 / (1 + math.exp(-logit))
    return -(z * math.log(p) + (1 - z) * math.log(1 - p))


def test_rpt_loss_equals_hand_computation():
    # one pair, H = 2 steps, K = 2 samples; label 1 = second preferred
    m0, m1 = torch.tensor([[0.2, -0.1]]), torch.tensor([[0.5, 0.3]])
    v0, v1 = torch.tensor([[0.0, math.log(4.0)]]), torch.tensor([[math.log(0.25), 0.0]])
    e0 = torch.tensor([[[1.0, -1.0]], [[0.5, 2.0]]])  # (K, B, H)
    e1 = torch.tensor([[[-0.5, 0.0]], [[1.0, 1.0]]])
    label = torch.tensor([1.0])
    lam, alpha, eta = 0.3, 0.05, 4.0
    out = rpt_loss((m0, m1), (v0, v1), label, (e0, e1), lam, alpha, eta, "sum", "sum")

    ce_mean = _bce((0.5 + 0.3) - (0.2 - 0.1), 1.0)
    sd0, sd1 = [1.0, 2.0], [0.5, 1.0]
    ce_samples = 0.0
    for k in range(2):
        b0 = sum(m + s * e for m, s, e in zip([0.2, -0.1], sd0, e0[k, 0].tolist()))
        b1 = sum(m + s * e for m, s, e in zip([0.5, 0.3], sd1, e1[k, 0].tolist()))
        ce_samples += _bce(b1 - b0, 1.0) / 2
    h = lambda logvars: sum(0.5 * math.log(2 * math.pi * math.e * math.exp(lv)) for lv in logvars)
    floor = (max(0.0, eta - h([0.0, math.log(4.0)])) + max(0.0, eta - h([math.log(0.25), 0.0]))) / 2
    expected = ce_mean + lam * ce_samples + alpha * floor
    assert math.isclose(out["loss"].item(), expected, rel_tol=1e-5)
    assert math.isclose(out["ce_samples"].item(), ce_samples, rel_tol=1e-5)
    assert math.isclose(out["floor"].item(), floor, rel_tol=1e-5) and floor > 0


def test_losses_keep_the_seed_axis():
    first, second = torch.randn(3, 8), torch.randn(3, 8)
    label = torch.randint(0, 2, (3, 8)).float()
    ce = preference_ce(first, second, label)
    assert ce.shape == (3,)
    assert torch.allclose(ce[1], preference_ce(first[1], second[1], label[1]))
    assert segment_entropy(torch.zeros(3, 8, 5), "sum").shape == (3, 8)


def _tiny_rpt(seed: int = 0):
    cfg = tiny_config(pt={"embed_dim": 16, "num_heads": 2, "pref_attn_dim": 8, "dropout": 0.0})
    return build_model(architecture("rpt", cfg.pt, cfg.rpt, obs_dim=3, action_dim=2, segment_length=6), seed)


def _segments(seed: int, count: int = 16):
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(count, 6, 3, generator=g), torch.randn(count, 6, 2, generator=g)
    return obs, act


def _rpt_batch_loss(model, obs, act, lam, alpha, eta, noise_seed=0):
    out = model(obs, act)
    mean, log_var = out["reward"].chunk(2), out["log_var"].chunk(2)
    true = obs[..., 0].sum(-1).chunk(2)
    label = (true[1] > true[0]).float()
    g = torch.Generator().manual_seed(noise_seed)
    noise = torch.randn(2, 5, *mean[0].shape, generator=g)
    return rpt_loss(mean, log_var, label, (noise[0], noise[1]), lam, alpha, eta)


def test_gradients_reach_both_branches_only_through_the_samples():
    model = _tiny_rpt()
    obs, act = _segments(0)
    _rpt_batch_loss(model, obs, act, lam=0.5, alpha=0.0, eta=0.0)["loss"].backward()
    var_grad = sum(p.grad.abs().sum() for p in model.var_head.parameters())
    mean_grad = sum(p.grad.abs().sum() for p in model.mean_head.parameters())
    assert var_grad > 0 and mean_grad > 0
    model.zero_grad()
    _rpt_batch_loss(model, obs, act, lam=0.0, alpha=0.0, eta=0.0)["loss"].backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in model.var_head.parameters())


def _train_entropy(alpha: float, eta: float, steps: int = 60) -> tuple[float, float]:
    model = _tiny_rpt(1)
    obs, act = _segments(1, 16)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    start = None
    for step in range(steps):
        out = _rpt_batch_loss(model, obs, act, lam=1.0, alpha=alpha, eta=eta, noise_seed=step)
        start = out["entropy"].item() if start is None else start
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
    return start, out["entropy"].item()


@pytest.mark.slow
def test_entropy_floor_stops_variance_collapse():
    start, free = _train_entropy(alpha=0.0, eta=0.0)
    _, floored = _train_entropy(alpha=1.0, eta=start)
    assert free < start - 3.0, "the unregularised sampled-reward CE should shrink the variance"
    assert floored > start - 0.5, "the entropy floor should hold the segment entropy near eta"


def test_pseudo_labels_only_from_confident_pairs():
    first = torch.tensor([0.0, 0.0, 0.0])
    second = torch.tensor([3.0, -3.0, 0.1])  # confident 2nd, confident 1st, unsure
    loss, ratio = pseudo_label_ce(first, second, tau=0.9)
    assert math.isclose(ratio.item(), 2 / 3, rel_tol=1e-6)
    expected = (_bce(3.0, 1.0) + _bce(-3.0, 0.0)) / (2 + 1e-4)
    assert math.isclose(loss.item(), expected, rel_tol=1e-4)
    none, zero = pseudo_label_ce(first, torch.tensor([0.1, 0.0, -0.1]), tau=0.9)
    assert none.item() == 0.0 and zero.item() == 0.0
