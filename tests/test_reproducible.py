"""Reproducible outputs: no clock or machine in stores, DVC outs and tracked metrics (timings live in
reports/timings), and per-seed PT dropout streams, so a batched seed equals the seed alone."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from pipeline.reward.train import segment_score, train_ensemble
from tests.conftest import tiny_config, tiny_params
from tests.test_reward_model import TINY, synthetic

CLOCK_WORDS = ("second", "time", "host", "date", "elapsed", "duration")


def clock_keys(value, prefix: str = "") -> list[str]:
    """Keys anywhere in a JSON-like value that look like a timing or a machine name."""
    if isinstance(value, dict):
        found = [f"{prefix}{k}" for k in value if any(w in str(k).lower() for w in CLOCK_WORDS)]
        return found + [key for k, v in value.items() for key in clock_keys(v, f"{prefix}{k}.")]
    if isinstance(value, list):
        return [key for v in value for key in clock_keys(v, prefix)]
    return []


def test_policy_and_evaluate_twice_give_byte_identical_outputs(tmp_path, monkeypatch):
    """Same inputs, same params: the same policy.pt, train.json and reports/eval JSON, byte for
    byte (so `dvc metrics diff` and `git diff` show no noise); timings only in reports/timings."""
    from pipeline.artifacts import write_store
    from pipeline.collect.scripted import collect_scripted
    from stages.cli import app

    monkeypatch.chdir(tmp_path)
    arrays, attrs = collect_scripted("window-open", tiny_config().target, seed=0)
    write_store("t.zarr", "target", arrays, attrs)
    with open("params.yaml", "w") as f:
        yaml.safe_dump(tiny_params(iql={"hidden": [16], "steps": 4, "eval_interval": 2, "batch_size": 8},
                                   eval={"episodes": 2, "curve_episodes": 1, "num_envs": 2, "episode_length": 20},
                                   video={"enabled": False}), f)
    runner, outputs = CliRunner(), []
    for attempt in ("a", "b"):
        res = runner.invoke(app, ["policy", "--target", "t.zarr", "--rewards", "ground-truth", "--seeds", "0,1",
                                  "--out", f"{attempt}/run", "--curves", f"{attempt}/run.tsv"])
        assert res.exit_code == 0, res.output
        res = runner.invoke(app, ["evaluate", "--policy", f"{attempt}/run", "--out", f"{attempt}/eval.json"])
        assert res.exit_code == 0, res.output
        outputs.append([(tmp_path / attempt / name).read_bytes() for name in ("run/policy.pt", "run/train.json", "eval.json")])
    assert outputs[0] == outputs[1]
    train, metrics = json.loads(outputs[0][1]), json.loads(outputs[0][2])
    assert clock_keys(train) == [] and clock_keys(metrics) == [] and "device" not in train
    timings = {p.name: json.loads(p.read_text()) for p in (tmp_path / "reports/timings").iterdir()}
    assert timings["run.policy.json"]["train_seconds"] > 0 and timings["run.evaluate.json"]["eval_seconds"] > 0


def test_robomimic_target_attributes_do_not_depend_on_the_clock(tmp_path):
    """Two generations of the same tiny scripted MH dataset: identical store attributes."""
    from pipeline.collect.robomimic_mh import collect_scripted_mh

    rm = tiny_config().robomimic
    cfg = tiny_config(robomimic={"demos_per_operator": 1, "levels": ["better"], "horizons": {**rm.horizons, "lift": 40},
                                 "segment_length": 10, "num_segments": 4})
    attrs = [json.dumps(collect_scripted_mh("lift-mh", cfg, tmp_path / "lift.hdf5")[1], sort_keys=True, default=str)
             for i in range(2)]
    assert attrs[0] == attrs[1]
    assert clock_keys(json.loads(attrs[0])) == [] and json.loads(attrs[0])["generation"] == {"env_steps": 80}


@pytest.mark.parametrize("kind", ["pt", "rpt"])
def test_batched_seed_equals_the_seed_alone_with_dropout_on(kind):
    """Seeds [0, 1] batched and [1] alone, dropout 0.2: seed 1's weights and rewards agree (its
    dropout masks come from its own generator, not from a stream shared with seed 0)."""
    data = synthetic(40, 60)
    cfg = tiny_config(pt={**TINY, "batch_size": 16, "epochs": 3, "lr": 1e-3, "dropout": 0.2, "holdout_fraction": 0.2},
                      rpt={"eta": 5.0})
    batched, alone = (train_ensemble(data, kind, cfg.pt, cfg.rpt, cfg.pt_semi, seeds=s, progress=False) for s in ([0, 1], [1]))
    together, single = batched.ensemble.state_dict(1), alone.ensemble.state_dict(0)
    # biases with a true gradient of 0 (a key bias under softmax, a reward offset under
    # Bradley-Terry) take +-lr Adam steps on round-off; they change no preference (checked below).
    # So may a rare weight whose gradient is ~0 (a unit that dropout and GELU silence): at most
    # 0.1% of a tensor, by at most a few warm-up steps
    dim = TINY["embed_dim"]
    blind = {"pref_attn.bias": slice(TINY["pref_attn_dim"], None), "mean_head.2.bias": slice(None),
             "blocks.0.qkv.bias": slice(dim, 2 * dim)}
    for name, value in single.items():
        keep = torch.ones_like(value, dtype=torch.bool)
        if name in blind:
            keep[blind[name]] = False
        a, b = together[name][keep], value[keep]
        off = ~torch.isclose(a, b, atol=2e-5, rtol=1e-4)
        assert off.sum() <= off.numel() // 1000 and not ((a - b).abs() >= 1e-4).any(), (name, int(off.sum()))
    obs, act = torch.as_tensor(data.seg_obs), torch.as_tensor(data.seg_act)
    models = (batched.ensemble.models()[1], alone.ensemble.models()[0])
    with torch.no_grad():
        outs = [m(obs, act) for m in models]
    score = [segment_score(o, cfg.rpt) for o in outs]
    assert torch.allclose(score[0][1:] - score[0][:-1], score[1][1:] - score[1][:-1], atol=1e-4)
    rewards = [o["reward"] - o["reward"].mean() for o in outs]  # up to the blind offset
    assert torch.allclose(rewards[0], rewards[1], atol=1e-4)
    # dropout did act: the same seed trained without it ends elsewhere
    no_dropout = tiny_config(pt={**TINY, "batch_size": 16, "epochs": 3, "lr": 1e-3, "dropout": 0.0, "holdout_fraction": 0.2},
                             rpt={"eta": 5.0})
    plain = train_ensemble(data, kind, no_dropout.pt, no_dropout.rpt, no_dropout.pt_semi, seeds=[1], progress=False)
    assert not np.allclose(plain.ensemble.state_dict(0)["embed_state.weight"], single["embed_state.weight"], atol=1e-4)
