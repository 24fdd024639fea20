"""Several runs on one target store trained as one IQL model (`pearl policy` with repeated
--rewards/--out): each run's folder, curve and timings as if it had trained alone."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from pipeline.artifacts import write_store
from pipeline.collect.scripted import collect_scripted
from pipeline.runners.policy import PolicyPaths, check_batchable, run, run_batched
from pipeline.runners.policy_folder import read_policy
from tests.conftest import tiny_config, tiny_params

SMALL = {"iql": {"hidden": [16, 16], "steps": 6, "eval_interval": 3, "batch_size": 8},
         "eval": {"curve_episodes": 1, "num_envs": 2, "episode_length": 20}}


@pytest.fixture(scope="module")
def target(tmp_path_factory) -> Path:
    arrays, attrs = collect_scripted("window-open", tiny_config().target, seed=0)
    return write_store(tmp_path_factory.mktemp("batched") / "window-open.zarr", "target", arrays, attrs)


def paths(root: Path, target: Path, rewards: str, name: str) -> PolicyPaths:
    return PolicyPaths(target, rewards, root / "policies" / name, root / "curves" / f"{name}.tsv", (0, 3))


def test_runs_trained_as_one_model_equal_runs_trained_alone(target, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the timings go to reports/timings/ under the working directory
    cfg = tiny_config(**SMALL)
    runs = [paths(tmp_path / "together", target, spec, spec) for spec in ("ground-truth", "constant")]
    run_batched(cfg, runs)
    timing = json.loads((tmp_path / "reports/timings/ground-truth.policy.json").read_text())
    assert timing["batched_with"] == ["constant"] and timing["seeds"] == 2
    # alone, each run writes its own timings, without the field
    for spec, together in zip(("ground-truth", "constant"), runs):
        alone = paths(tmp_path / "alone", target, spec, spec)
        run(cfg, alone)
        (m_together, meta_together), (m_alone, meta_alone) = read_policy(together.out), read_policy(alone.out)
        assert m_together.seeds == m_alone.seeds == [0, 3]
        assert meta_together["rewards"] == meta_alone["rewards"] == spec
        for (key, a), b in zip(m_together.state_dict().items(), m_alone.state_dict().values()):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=key)
        curve_together = json.loads(together.curves.with_suffix(".json").read_text())
        curve_alone = json.loads(alone.curves.with_suffix(".json").read_text())
        assert [row["step"] for row in curve_together] == [3, 6]
        for row, row_alone in zip(curve_together, curve_alone):
            assert {k: v for k, v in row.items() if k.startswith("success")} == \
                {k: v for k, v in row_alone.items() if k.startswith("success")}
            assert set(row) >= {"success_seed0", "success_seed3", "critic_loss_mean"}
            assert row["critic_loss_mean"] == pytest.approx(row_alone["critic_loss_mean"], rel=1e-5)


def test_a_split_model_keeps_each_members_weights(target):
    from pipeline.rl.iql import BatchedIQL

    cfg = tiny_config(**SMALL).iql
    model = BatchedIQL(cfg, [0, 1, 2], 39, 4)
    part = model.select([2, 0])
    assert part.seeds == [2, 0]
    torch.testing.assert_close(part.critic.layers[0].weight, model.critic.layers[0].weight[[4, 5, 0, 1]])
    torch.testing.assert_close(part.actor.layers[1].bias, model.actor.layers[1].bias[[2, 0]])
    torch.testing.assert_close(part.log_std, model.log_std[[2, 0]])


@pytest.mark.parametrize("change, message", [
    ({"target": Path("other.zarr")}, "share one target store"),
    ({"out": Path("same")}, "distinct --out"),
])
def test_runs_that_cannot_share_a_model_are_refused(change, message, target, tmp_path):
    first = paths(tmp_path, target, "ground-truth", "a")
    second = replace(paths(tmp_path, target, "constant", "b"), **change)
    if "out" in change:
        first = replace(first, out=change["out"])
    with pytest.raises(ValueError, match=message):
        check_batchable([first, second])


def test_pearl_policy_takes_repeated_rewards_and_outs(target, tmp_path, monkeypatch):
    from stages.cli import app

    monkeypatch.chdir(tmp_path)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(tiny_params(**SMALL)))
    args = ["policy", "--target", str(target), "--num-seeds", "2", "--params", "params.yaml",
            "--rewards", "ground-truth", "--out", "data/policies/gt", "--rewards", "constant", "--out", "data/policies/control"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    for name, spec in (("gt", "ground-truth"), ("control", "constant")):
        model, meta = read_policy(tmp_path / "data/policies" / name)
        assert model.seeds == [0, 1] and meta["rewards"] == spec
        assert (tmp_path / "reports/curves" / f"{name}.tsv").is_file()  # the default curve path per run
