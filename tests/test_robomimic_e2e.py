"""Robomimic pairs through the whole chain (issue 7): square-mh -> lift-mh with
`pearl source/target/labels/reward/policy/evaluate` on tiny budgets, in-process via the CLI app;
PT+Sim is a documented "not applicable" (53 vs 49 observation dims); IQL's per-suite override."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pipeline.artifacts import read_store
from pipeline.config import load_config
from pipeline.evaluate import EnvPool
from stages.cli import app
from tests.conftest import REPO, tiny_config

SOURCE, TARGET = "square-mh", "lift-mh"


def tiny_robomimic_params(repo_root: Path, path: Path) -> Path:
    """The quick profile shrunk to seconds: 4 demos of <= 80 steps per task, H=20, 12 labels, 40 IQL steps."""
    p = yaml.safe_load((repo_root / "params.yaml").read_text())
    p.update(sources=[SOURCE], targets=[TARGET], device="cpu")
    p["robomimic"].update(demos_per_operator=1, levels=["better", "okay"], horizons={"lift": 80, "can": 80, "square": 80},
                          segment_length=20, num_segments=30)
    p["labels"].update(num_labels=12, methods=["scripted", "similarity", "cpa"])
    p["pt"].update(embed_dim=16, pref_attn_dim=16, epochs=2, threads=1)
    p["iql"].update(hidden=[32, 32], steps=40, eval_interval=20, batch_size=32)
    p["eval"].update(episodes=2, curve_episodes=1, num_envs=1, episode_length=30)
    p["video"]["enabled"] = False
    p["columns"] = [{"labels": "cpa", "reward": "pt", "policy": "iql", "seeds": 1}]  # the cell square-mh-lift-mh-cpa-pt
    path.write_text(yaml.safe_dump(p, sort_keys=False))
    load_config(path)  # the tiny profile itself must be valid
    return path


def pearl(*args: str) -> str:
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, f"pearl {' '.join(map(str, args))} failed:\n{result.output}\n{result.exception!r}"
    return result.output


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """Run every stage once; the tests below inspect the outputs."""
    work = tmp_path_factory.mktemp("rm_e2e")
    params = tiny_robomimic_params(REPO, work / "params.yaml")
    mp = pytest.MonkeyPatch()
    mp.chdir(work)  # the scripted_mh collector writes data/robomimic/<task>.hdf5 relative to the cwd
    try:
        out = {"work": work}
        pearl("source", SOURCE, "--out", work / "source.zarr", "--params", params)
        pearl("target", TARGET, "--out", work / "target.zarr", "--params", params)
        for method in ("cpa", "similarity"):
            out[method] = pearl("labels", SOURCE, TARGET, method, "--source-store", work / "source.zarr",
                                "--target-store", work / "target.zarr", "--out", work / f"labels-{method}.zarr",
                                "--metrics", work / f"labels-{method}.json", "--params", params)
        pearl("reward", "--labels", work / "labels-cpa.zarr", "--target", work / "target.zarr", "--model", "pt",
              "--num-seeds", 1, "--out", work / "rewards", "--metrics", work / "rewards.json", "--params", params)
        pearl("policy", "--target", work / "target.zarr", "--rewards", work / "rewards/rewards.zarr",
              "--out", work / "policies/run", "--curves", work / "curve.tsv", "--params", params)
        pearl("evaluate", "--policy", work / "policies/run", "--out", work / "eval.json", "--params", params)
    finally:
        mp.undo()
    return out


@pytest.mark.slow
def test_square_to_lift_runs_through_every_stage(chain):
    work = chain["work"]
    source, target = read_store(work / "source.zarr", "source"), read_store(work / "target.zarr", "target")
    assert source.attrs["obs_dim"] == 53 and target.attrs["obs_dim"] == 49 and target.attrs["action_dim"] == 7
    cpa = json.loads((work / "labels-cpa.json").read_text())
    assert cpa["num_labels"] == 12 and cpa["pair"] == f"{SOURCE}->{TARGET}"
    assert (work / "data/robomimic/lift-mh.hdf5").is_file()
    evaluation = json.loads((work / "eval.json").read_text())
    assert evaluation["task"] == TARGET and evaluation["episodes_per_seed"] == 2 and len(evaluation["success"]) == 1
    train = json.loads((work / "policies/run/train.json").read_text())
    assert train["obs_dim"] == 49


@pytest.mark.slow
def test_similarity_is_a_documented_skip_for_differing_obs_dims(chain):
    work = chain["work"]
    assert "not applicable" in chain["similarity"]
    metrics = json.loads((work / "labels-similarity.json").read_text())
    assert metrics["applicable"] is False and metrics["num_labels"] == 0 and "obs_dim" in metrics["reason"]
    store = read_store(work / "labels-similarity.zarr", "labels")
    assert store.attrs["applicable"] is False and len(store["label"]) == 0


def test_cross_suite_pairs_are_not_applicable():
    from pipeline.runners.labels import not_applicable

    dims = {"obs_dim": 39, "action_dim": 4}
    assert "different suites" in not_applicable("cpa", "faucet-close", "lift-mh", dims, dims)
    assert not_applicable("cpa", "square-mh", "lift-mh", {"obs_dim": 53, "action_dim": 7}, {"obs_dim": 49, "action_dim": 7}) is None
    assert not_applicable("similarity", "square-mh", "can-mh", {"obs_dim": 53, "action_dim": 7}, {"obs_dim": 53, "action_dim": 7}) is None


def test_iql_override_applies_to_robomimic_targets_only():
    cfg = tiny_config().iql  # the quick profile's: Meta-World values, Robomimic overrides 0.5 / 0.1
    assert cfg.for_task("window-open") is cfg and (cfg.temperature, cfg.dropout) == (3.0, 0.0)
    rm = cfg.for_task("can-mh")
    assert (rm.temperature, rm.dropout) == (0.5, 0.1) and rm.steps == cfg.steps
    partial = tiny_config(iql={"robomimic": {"temperature": None, "dropout": 0.2}}).iql.for_task("lift-mh")
    assert (partial.temperature, partial.dropout) == (3.0, 0.2)


def test_robomimic_pool_reseeding_makes_episodes_independent_of_the_slot():
    """Episode k must not depend on which pooled env plays it nor on what that env played before."""
    pool = EnvPool(TARGET, 2, episode_length=5)
    first = pool.start(0, 7)
    other = pool.start(1, 3)
    again = pool.start(1, 7)  # another env (built with another seed), after another episode
    pool.close()
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
