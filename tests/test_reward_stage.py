"""reward@<run> end to end on a tiny real Meta-World target store, and its DVC parameter tracking."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pipeline.artifacts import read_store, target_fingerprint, write_store
from pipeline.collect.scripted import collect_scripted
from pipeline.reward.transformer import load_checkpoint
from stages.cli import app
from tests.conftest import oracle_pairs, tiny_config, tiny_params

TINY_REWARD = {"pt": {"embed_dim": 16, "num_heads": 2, "pref_attn_dim": 8, "epochs": 3, "batch_size": 32,
                      "lr": 1.0e-3, "relabel_batch": 64, "threads": 1}, "rpt": {"eta": 10.0}}


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> tuple[Path, Path, Path]:
    """A tiny real window-open target store, 40 scripted labels on its segments, a params file."""
    root = tmp_path_factory.mktemp("reward")
    cfg = tiny_config()
    arrays, attrs = collect_scripted("window-open", cfg.target, seed=0)
    target = write_store(root / "target.zarr", "target", arrays, attrs)
    store = read_store(target, "target")
    first, second, oracle = oracle_pairs(store, 40)
    label = oracle.copy()
    label[:4] = 1 - label[:4]  # a few wrong labels, as a transferred label set has
    labels = write_store(root / "labels.zarr", "labels", {
        "first": first, "second": second, "label": label, "raw_score": label, "oracle_label": oracle},
        {"method": "scripted", "source_task": "faucet-close", "target_task": "window-open",
         "target_fingerprint": target_fingerprint(store)})
    params = root / "params.yaml"
    params.write_text(yaml.safe_dump(tiny_params(**TINY_REWARD)))
    return target, labels, params


def _run(stores, model: str, out: Path, seeds: int = 2) -> dict:
    target, labels, params = stores
    metrics = out.parent / f"{out.name}.json"
    result = CliRunner().invoke(app, ["reward", "--labels", str(labels), "--target", str(target), "--model", model,
                                      "--num-seeds", str(seeds), "--out", str(out), "--metrics", str(metrics),
                                      "--params", str(params)])
    assert result.exit_code == 0, result.output
    return json.loads(metrics.read_text())


@pytest.mark.parametrize("model", ["pt", "rpt", "pt_semi"])
def test_reward_stage_writes_models_rewards_and_metrics(stores, tmp_path, model):
    metrics = _run(stores, model, tmp_path / f"run-{model}")
    target = read_store(stores[0], "target")
    rewards = read_store(tmp_path / f"run-{model}" / "rewards.zarr", "rewards")
    n = len(target["rewards"])
    assert rewards["raw"].shape == rewards["normalised"].shape == (2, n)
    assert rewards["seeds"].tolist() == [0, 1] and rewards.attrs["params"]["pt"]["embed_dim"] == 16
    assert ("rpt" in rewards.attrs["params"]) == (model == "rpt")
    # normalised = raw * episode length / return range, per seed
    episode = target["episode_id"]
    for row in range(2):
        ret = np.bincount(episode, weights=rewards["normalised"][row])
        assert ret.max() - ret.min() == pytest.approx(60.0, rel=1e-4)
    for key in ("heldout_accuracy", "heldout_oracle_accuracy", "oracle_accuracy_all_pairs", "return_pearson", "return_spearman"):
        assert key in metrics and len(metrics["per_seed"]) == 2 and key in metrics["per_seed"][0]
    assert metrics["label_oracle_agreement"] == pytest.approx(36 / 40, abs=0.03)
    loaded, extra = load_checkpoint(tmp_path / f"run-{model}" / "seed1.pt")
    assert extra["seed"] == 1 and loaded.arch.head == ("rpt" if model == "rpt" else "pt")


def test_reward_stage_is_deterministic(stores, tmp_path):
    _run(stores, "rpt", tmp_path / "a", seeds=1)
    _run(stores, "rpt", tmp_path / "b", seeds=1)
    a, b = (read_store(tmp_path / x / "rewards.zarr", "rewards")["raw"] for x in "ab")
    assert np.array_equal(a, b)


def test_reward_stage_takes_a_seed_list_as_pearl_policy_does(stores, tmp_path):
    """``--seeds`` is a list in every stage (``--num-seeds N`` the count): the store's rows follow it."""
    target, labels, params = stores
    args = ["reward", "--labels", str(labels), "--target", str(target), "--out", str(tmp_path / "run"),
            "--metrics", str(tmp_path / "run.json"), "--params", str(params)]
    result = CliRunner().invoke(app, [*args, "--seeds", "3,1"])
    assert result.exit_code == 0, result.output
    assert read_store(tmp_path / "run" / "rewards.zarr", "rewards")["seeds"].tolist() == [3, 1]
    assert (tmp_path / "run" / "seed3.pt").is_file() and (tmp_path / "run" / "seed1.pt").is_file()
    repeated = CliRunner().invoke(app, [*args, "--seeds", "1,1"])
    assert repeated.exit_code == 2 and "--seeds '1,1'" in repeated.output


def test_reward_stage_names_a_bad_label_store(stores, tmp_path):
    target, _, params = stores
    result = CliRunner().invoke(app, ["reward", "--labels", str(tmp_path / "missing.zarr"), "--target", str(target),
                                      "--out", str(tmp_path / "x"), "--params", str(params)])
    assert result.exit_code == 2 and "missing.zarr" in result.output


def test_rpt_params_rerun_only_rpt_members(repo_root):
    """`dvc exp run -S rpt.lambda=...` must invalidate RPT runs only: check the resolved stages."""
    from dvc.repo import Repo

    with Repo(str(repo_root)) as repo:
        stages = [s for s in repo.index.stages if s.name.startswith("reward@")]
        assert stages, "dvc.yaml has no reward@<run> members"
        for stage in stages:
            tracked = {key for dep in stage.deps if hasattr(dep, "params") for key in dep.params}
            run = next(o.def_path for o in stage.outs if o.def_path.startswith("data/rewards/"))  # <s>-<t>-<labels>-<model>
            model = "rpt" if run.endswith("-rpt") else "pt_semi" if run.endswith("-pt_semi") else "pt"
            assert f"--model {model}" in stage.cmd
            assert {"seed", "pt"} <= tracked
            assert ("rpt" in tracked) == (model == "rpt") and ("pt_semi" in tracked) == (model == "pt_semi"), stage.name


def test_reward_params_validate_with_clear_errors(repo_root):
    from pipeline.config import ConfigError, load_config, parse_config
    from pipeline.profiles import profile_params

    quick, paper = load_config(repo_root / "params.yaml"), parse_config(profile_params("paper", repo_root / "profiles"))
    assert paper.pt.embed_dim == 256 and paper.pt.lr == 1.0e-4 and quick.rpt.lambda_ == 0.1
    assert (quick.rpt.samples, quick.rpt.eta, quick.rpt.alpha) == (5, 100.0, 0.01)
    with pytest.raises(ConfigError, match=r"rpt.lambda = -1"):
        tiny_config(rpt={"lambda": -1})
    with pytest.raises(ConfigError, match=r"divisible by num_heads"):
        tiny_config(pt={"embed_dim": 30, "num_heads": 4})
