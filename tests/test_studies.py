"""The paper's studies as DVC experiments: overrides, queueing, `dvc exp show` tables, metrics diff."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time

import pytest
import yaml
from dvc.utils.hydra import apply_overrides

from pipeline.config import load_config
from pipeline import stats
from pipeline.studies import STUDIES, TABLE_CELLS, experiments_from_exp_show, markdown, point_overrides, quick_budget, study_table
from tests.test_dvc_foundation import BIN, copy_repo, run
from tests.test_e2e import tiny_profile


def overridden_config(repo_root, tmp_path, overrides):
    copy = tmp_path / "params.yaml"
    shutil.copyfile(repo_root / "params.yaml", copy)
    apply_overrides(str(copy), overrides)
    return load_config(copy)


def stdout_of(cmd, cwd) -> str:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=True).stdout


@pytest.mark.parametrize("name", sorted(STUDIES))
def test_every_study_point_is_a_valid_experiment_with_only_the_study_runs(repo_root, tmp_path, name):
    study, base = STUDIES[name], load_config(repo_root / "params.yaml")
    pairs = study.paper_pairs if study.all_pairs_in_quick else (("faucet-close", "window-open"),)
    for point in study.points:
        cfg = overridden_config(repo_root, tmp_path, point_overrides(study, point, pairs, 2, base))
        expected = {cell.run_name(pair) for cell in point.cells for pair in pairs}
        assert set(cfg.runs) == expected and not cfg.ipl_runs and set(cfg.cells()) == expected  # no column cells
        assert set(cfg.labels.methods) == set(study.label_methods(point))
        assert cfg.iql.steps <= base.iql.steps and not cfg.video.enabled
        written = yaml.safe_load((tmp_path / "params.yaml").read_text())
        for override in point.overrides:  # the axis value landed where the study says
            key, value = override.split("=")
            node = written
            for part in key.split("."):
                node = node[part]
            assert node == yaml.safe_load(value), override


def test_quick_budget_never_raises_a_budget(repo_root, tmp_path):
    small = overridden_config(repo_root, tmp_path, ["iql.steps=20", "iql.eval_interval=10", "eval.episodes=2"])
    assert quick_budget(small)[:3] == ["iql.steps=20", "iql.eval_interval=10", "eval.episodes=2"]


def test_quick_budget_caps_samples_not_steps(repo_root, tmp_path):
    # the cut's compute is steps x batch: 3000 steps at batch 256 and 4x the steps at a quarter of the batch
    for name in ("wide", "narrow"):
        (tmp_path / name).mkdir()
    wide = overridden_config(repo_root, tmp_path / "wide", ["iql.batch_size=256", "iql.steps=8000"])
    narrow = overridden_config(repo_root, tmp_path / "narrow", ["iql.batch_size=64", "iql.steps=32000"])
    assert quick_budget(wide)[:2] == ["iql.steps=3000", "iql.eval_interval=3000"]
    assert quick_budget(narrow)[:2] == ["iql.steps=12000", "iql.eval_interval=8000"]


def test_few_shot_points_compare_rpt_on_mixed_labels_with_pt_on_the_oracle_pairs():
    study = STUDIES["few-shot"]
    assert [p.value for p in study.points] == [0, 5, 10, 15, 20]
    assert [c.labels for c in study.points[0].cells] == ["mixed"]  # PT has no labels at F_oracle = 0
    assert {(c.labels, c.reward) for c in study.points[2].cells} == {("mixed", "rpt"), ("few_shot_oracle", "pt")}


def wait_for_queue(repo, timeout=900):
    deadline = time.time() + timeout
    while time.time() < deadline:
        status = run(["dvc", "queue", "status"], repo)
        if not any(word in status for word in ("Queued", "Running")):
            return status
        time.sleep(5)
    raise AssertionError(f"queue still busy after {timeout} s:\n{status}")


@pytest.mark.slow
def test_queue_a_study_then_report_show_and_diff_it(repo_root, tmp_path, monkeypatch):
    """`pearl study queue` + `dvc queue start` on a tiny profile, then `pearl study report`,
    `dvc exp show` and `dvc metrics diff` between two of its experiments."""
    for var, value in (("GIT_AUTHOR_NAME", "t"), ("GIT_AUTHOR_EMAIL", "t@t"), ("GIT_COMMITTER_NAME", "t"), ("GIT_COMMITTER_EMAIL", "t@t")):
        monkeypatch.setenv(var, value)
    repo = copy_repo(repo_root, tmp_path / "repo")
    tiny_profile(repo / "params.yaml", compile_iql=False)
    run(["git", "commit", "-qam", "tiny profile"], repo)

    run(["pearl", "study", "queue", "cost-function", "--start", "--jobs", "1"], repo)
    status = wait_for_queue(repo)
    assert "Failed" not in status, run(["dvc", "queue", "logs", "cost-function-cosine"], repo)

    shown = json.loads(stdout_of(["dvc", "exp", "show", "--json"], repo))
    experiments = experiments_from_exp_show(shown)
    assert {"cost-function-euclidean", "cost-function-cosine"} <= set(experiments)
    cosine = experiments["cost-function-cosine"]
    assert cosine["params"]["cpa"]["cost"] == "cosine"
    assert "reports/eval/faucet-close-window-open-cpa-rpt.json" in cosine["metrics"]
    rows = study_table(STUDIES["cost-function"], experiments, (("faucet-close", "window-open"),))
    assert all(0.0 <= r["success_mean"] <= 1.0 and r["label_accuracy"] is not None for r in rows)

    run(["pearl", "study", "report", "cost-function"], repo)
    table = (repo / "reports/studies/cost-function.md").read_text()
    assert "cosine" in table and "euclidean" in table and "not run" not in table
    assert (repo / "reports/studies/cost-function.png").stat().st_size > 0

    diff = json.loads(stdout_of(["dvc", "metrics", "diff", "cost-function-euclidean", "cost-function-cosine", "--json"], repo))
    labels = diff["reports/labels/faucet-close-window-open-cpa.json"]  # only changed metrics are listed
    assert labels and all({"old", "new"} <= set(change) for change in labels.values()), labels
    params = yaml.safe_load((repo / "params.yaml").read_text())
    assert params["cpa"]["cost"] == "euclidean", "queued experiments must leave the workspace's params alone"


def test_store_draws_reruns_the_results_table_at_its_own_budget(repo_root, tmp_path):
    study, base = STUDIES["store-draws"], load_config(repo_root / "params.yaml")
    table = {(c.labels, c.reward) for c in base.columns}
    assert {(c.labels, c.reward) for c in TABLE_CELLS} == table  # in step with params.yaml's columns
    assert [p.value for p in study.points] == [0, 1, 2] and study.default_seeds == 5
    cfg = overridden_config(repo_root, tmp_path, point_overrides(study, study.points[1], (("faucet-close", "window-open"),), 5, base))
    assert cfg.seed == 1 and cfg.iql.steps == base.iql.steps and cfg.eval.episodes == base.eval.episodes
    assert all(run.seeds == 5 for run in cfg.runs.values())


def _experiment(rev: str, success: dict[str, list[float]]) -> dict:
    """A `dvc exp show` entry whose evaluations list their per-seed rates (as a read_file would give them)."""
    metrics = {f"reports/eval/{name}.json": {"success": rates, "success_mean": sum(rates) / len(rates), "success_std": 0.0,
                                             "episodes_per_seed": 50} for name, rates in success.items()}
    return {"rev": rev, "timestamp": rev, "params": {"control": {"seeds": 2}}, "metrics": metrics}


def test_store_draws_pools_each_cell_over_the_points_with_points_as_strata():
    study, pair = STUDIES["store-draws"], ("faucet-close", "window-open")
    run = TABLE_CELLS[0].run_name(pair)
    experiments = {"store-draws-0": _experiment("a", {run: [1.0, 1.0], "control-window-open": [0.0, 0.2]}),
                   "store-draws-1": _experiment("b", {run: [1.0, 1.0], "control-window-open": [0.4, 0.2]})}
    rows = study_table(study, experiments, (pair,))
    assert [r["method"] for r in rows if r["value"] == 0][-2:] == ["Ground truth (reference)", "Control (no labels)"]
    assert all(r.get("missing") for r in rows if r["value"] == 2)  # not run: no pooled contribution
    pooled = {r["method"]: r for r in rows if r["value"] == "pooled"}
    assert set(pooled) == {"PT", "Control (no labels)"}  # cells without per-seed rates pool nothing
    assert pooled["PT"]["success_mean"] == 1.0 and pooled["PT"]["ci95"] == [1.0, 1.0] and pooled["PT"]["points"] == 2
    control = pooled["Control (no labels)"]
    assert control["success_mean"] == pytest.approx(0.2) and control["seeds"] == 4
    strata = [stats.SeedRates((0.0, 0.2), 50), stats.SeedRates((0.4, 0.2), 50)]
    assert control["ci95"] == pytest.approx(list(stats.interval(strata)))
    assert control["ci95"][0] < 0.2 < control["ci95"][1]
    assert "20.0 [" in markdown(study, rows, {}, "") and "(2 points)" in markdown(study, rows, {}, "")


def test_experiments_still_queued_or_running_are_not_reported():
    """`dvc exp show` lists a queued or running experiment with its baseline's (or the workspace's)
    metrics: a report must not take those for its own."""
    def group(name, state):
        data = {"timestamp": "2026-12-24T23:06:24", "params": {"params.yaml": {"data": {"seed": 1}}},
                "metrics": {"reports/eval/run.json": {"data": {"success_mean": 0.9}}}}
        executor = None if state is None else {"state": state, "name": "dvc-task"}
        return {"executor": executor, "name": name, "revs": [{"rev": f"{name}-rev", "name": name, "data": data, "error": None}]}

    shown = [{"rev": "workspace", "experiments": [group("done", "success"), group("ran-directly", None), group("queued", "queued"),
                                                  group("running", "running"), group("failed", "failed")]}]
    assert set(experiments_from_exp_show(shown)) == {"done", "ran-directly"}
