"""End to end: `dvc repro` of the whole DAG on a tiny profile in a temporary copy of the repo."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml

from pipeline.config import load_config
from tests.fingerprint import differences, fingerprint, platform_key
from tests.test_dvc_foundation import copy_repo, run

# the tiny run's outputs, recorded before the issue-16 refactor: a refactor must not change them
# (PEARL_RECORD_FINGERPRINT=1 records them again, after a change that is meant to alter results)
FINGERPRINT = Path(__file__).parent / "data" / "tiny_repro_fingerprint.json"


def tiny_profile(path, compile_iql: bool = True) -> None:
    """Shrink every budget of the quick profile; the DAG and the methods stay the same.
    ``compile_iql=False`` trains IQL eagerly: for the tests of queues and clusters, where each of
    up to ~12 IQL stages would otherwise compile its 20-step training (measured under load: 5-12 s warm, up to ~56 s cold);
    the compiled step stays covered here and in tests/test_iql_compile.py."""
    p = yaml.safe_load(path.read_text())
    p["source"]["segment_length"] = 20
    p["target"].update(episode_length=60, segment_length=20, num_segments=40)
    p["target"]["scripted"].update(episodes_per_level=1, random_episodes=1)
    p["target"]["curriculum"].update(episodes=4, random_episodes=1, query_every=2, query_window=2)
    for method in ("random_prior", "cpa_rank"):
        p["labels"][method].update(anchor_episodes=2, rollout_length=60)
    p["labels"]["num_labels"] = 12
    p["pt"].update(embed_dim=16, pref_attn_dim=16, epochs=2, threads=1)
    p["iql"].update(hidden=[32, 32], steps=20, eval_interval=10, batch_size=32, threads=1, compile=compile_iql)
    p["eval"].update(episodes=2, curve_episodes=1, num_envs=2, episode_length=60)
    p["video"]["enabled"] = False
    for column in p["columns"]:
        column["seeds"] = 2
    p["control"]["seeds"] = 2
    path.write_text(yaml.safe_dump(p, sort_keys=False))


@pytest.mark.slow
def test_tiny_dvc_repro_end_to_end(repo_root, tmp_path):
    repo = copy_repo(repo_root, tmp_path / "repo")
    tiny_profile(repo / "params.yaml")
    cfg = load_config(repo / "params.yaml")
    run(["dvc", "repro"], repo)

    iql_cells = {name: c for name, c in cfg.cells().items() if c.policy == "iql"}
    assert len(iql_cells) == len(cfg.columns) == 5  # PT, PT+Sim, PT+CPA, RPT+CPA, RPT+CPA-rank
    for name in iql_cells:
        assert (repo / f"data/rewards/{name}/rewards.zarr").is_dir()
        assert (repo / f"data/policies/{name}/policy.pt").is_file()
        metrics = json.loads((repo / f"reports/eval/{name}.json").read_text())
        assert len(metrics["success"]) == 2 and 0.0 <= metrics["success_mean"] <= 1.0
        assert json.loads((repo / f"reports/rewards/{name}.json").read_text())
    for target in cfg.targets:
        assert (repo / f"reports/eval/control-{target}.json").is_file()
        assert len(json.loads((repo / f"reports/eval/ground-truth-{target}.json").read_text())["success"]) == 2
    for method in cfg.labels.methods:
        label_metrics = json.loads((repo / f"reports/labels/faucet-close-window-open-{method}.json").read_text())
        assert label_metrics["num_labels"] == 12
    report = (repo / "reports/results.md").read_text()
    assert "faucet-close->window-open" in report and "RPT+CPA" in report and "Missing" not in report

    check_fingerprint(repo)

    shown = json.loads(run(["dvc", "metrics", "show", "--json"], repo))
    assert shown, "dvc metrics show found no metrics"

    # an RPT parameter invalidates the RPT run and what depends on it, never the PT runs
    status = run(["dvc", "status", "--json"], repo)
    assert json.loads(status) == {}, f"pipeline not up to date after repro: {status}"
    p = yaml.safe_load((repo / "params.yaml").read_text())
    p["rpt"]["lambda"] = 0.3
    (repo / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    stale = set(json.loads(run(["dvc", "status", "--json"], repo)))
    rewards = {name: cmd for name, cmd in stage_commands(repo).items() if name.startswith("reward@")}
    rpt_stages = {name for name, cmd in rewards.items() if "--model rpt" in cmd}
    assert rpt_stages and rpt_stages <= stale
    assert not {s for s in stale if s in rewards and s not in rpt_stages}
    assert not {s for s in stale if s.startswith(("labels@", "source@", "target@", "baselines@"))}


def check_fingerprint(repo) -> None:
    measured = {"platform": platform_key(), "prints": fingerprint(repo)}
    if os.environ.get("PEARL_RECORD_FINGERPRINT") == "1":
        FINGERPRINT.write_text(json.dumps(measured, indent=1, sort_keys=True) + "\n")
    recorded = json.loads(FINGERPRINT.read_text())
    same_platform = recorded["platform"] == measured["platform"]
    problems = differences(recorded["prints"], measured["prints"], compare_trained=same_platform)
    assert not problems, (f"{len(problems)} outputs differ from {FINGERPRINT.name} (recorded on {recorded['platform']}; "
                          f"torch-trained outputs compared: {same_platform}):\n" + "\n".join(problems[:20]))


def stage_commands(repo) -> dict[str, str]:
    """Stage name -> command, as DVC resolves dvc.yaml with the repo's params."""
    from dvc.repo import Repo

    with Repo(str(repo)) as dvc_repo:
        return {stage.name: stage.cmd for stage in dvc_repo.index.stages}


@pytest.mark.slow
def test_changing_targets_on_the_command_line_trains_the_new_pairs_cells(repo_root, tmp_path, monkeypatch):
    """`dvc exp run -S targets=[door-close]` validates and reproduces the columns on the new pair,
    with no edit of `columns` or `runs` (issue 12: it used to fail naming the hand-written runs)."""
    for var in ("GIT_AUTHOR_NAME", "GIT_COMMITTER_NAME"):
        monkeypatch.setenv(var, "t")
    for var in ("GIT_AUTHOR_EMAIL", "GIT_COMMITTER_EMAIL"):
        monkeypatch.setenv(var, "t@t")
    repo = copy_repo(repo_root, tmp_path / "repo")
    tiny_profile(repo / "params.yaml")
    p = yaml.safe_load((repo / "params.yaml").read_text())  # the cheapest DAG that still has every stage kind
    p["labels"]["methods"] = ["scripted"]
    p["columns"] = [{"labels": "scripted", "reward": "pt", "policy": "iql", "seeds": 1}]
    p["control"]["seeds"] = 1
    p["task_similarity"].update(max_transitions=200)
    p["task_similarity"]["rbm"]["steps"] = p["task_similarity"]["vae"]["steps"] = 5
    (repo / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    run(["git", "commit", "-qam", "tiny profile"], repo)

    out = run(["dvc", "exp", "run", "-S", "targets=[door-close]"], repo)
    for stage in ("target@door-close", "labels@faucet-close-door-close-scripted", "reward@faucet-close-door-close-column0",
                  "policy@faucet-close-door-close-column0", "evaluate@faucet-close-door-close-column0", "baselines@door-close"):
        assert f"Running stage '{stage}'" in out, stage
    assert "window-open" not in out
    metrics = json.loads((repo / "reports/eval/faucet-close-door-close-scripted-pt.json").read_text())
    assert len(metrics["success"]) == 1
    report = (repo / "reports/results.md").read_text()
    assert "faucet-close->door-close" in report and "Missing" not in report
    assert json.loads(run(["dvc", "status", "--json"], repo)) == {}


def test_cells_without_an_applicable_label_set_carry_a_record_through_every_stage(tmp_path, monkeypatch):
    """DVC's matrix has members for cross-suite pairs: their label set is "not applicable" (the labels
    stage's verdict), and reward, policy, evaluate and ipl then write records, never fail."""
    import numpy as np
    from typer.testing import CliRunner

    from pipeline.artifacts import write_store
    from pipeline.collect.scripted import collect_scripted
    from pipeline.config import parse_config
    from pipeline.report import build_report
    from stages.cli import app
    from tests.conftest import tiny_config, tiny_params

    monkeypatch.chdir(tmp_path)
    arrays, attrs = collect_scripted("window-open", tiny_config().target, seed=0)
    target = write_store(tmp_path / "target.zarr", "target", arrays, attrs)
    reason = "similarity compares source and target segments directly, but obs_dim differs"
    empty = {name: np.zeros(0, dtype) for name, dtype in (("first", np.int64), ("second", np.int64), ("label", np.float32),
                                                           ("raw_score", np.float64), ("oracle_label", np.float32))}
    labels = write_store(tmp_path / "labels.zarr", "labels", empty, {"method": "similarity", "source_task": "faucet-close",
                                                                     "target_task": "window-open", "applicable": False, "reason": reason})
    column = {"labels": "similarity", "reward": "pt", "policy": "iql", "seeds": 2}
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(tiny_params(columns=[column])))
    run_name, reports = "faucet-close-window-open-similarity-pt", tmp_path / "reports"

    def pearl(*args: str) -> None:
        result = CliRunner().invoke(app, [*args, "--params", str(params)])
        assert result.exit_code == 0 and "not applicable" in result.output, result.output

    pearl("reward", "--labels", str(labels), "--target", str(target), "--model", "pt", "--num-seeds", "2",
          "--out", f"data/rewards/{run_name}", "--metrics", f"reports/rewards/{run_name}.json")
    pearl("policy", "--target", str(target), "--rewards", f"data/rewards/{run_name}/rewards.zarr",
          "--out", f"data/policies/{run_name}", "--curves", f"reports/curves/{run_name}.tsv")
    pearl("evaluate", "--policy", f"data/policies/{run_name}", "--out", f"reports/eval/{run_name}.json")
    pearl("ipl", "--labels", str(labels), "--target", str(target), "--num-seeds", "1",
          "--out", "data/policies/ipl-cell", "--curves", "reports/curves/ipl-cell.tsv")
    for record in (reports / f"rewards/{run_name}.json", reports / f"eval/{run_name}.json",
                   tmp_path / f"data/rewards/{run_name}/not_applicable.json", tmp_path / "data/policies/ipl-cell/not_applicable.json"):
        assert json.loads(record.read_text()) == {"run": record.parent.name if record.name == "not_applicable.json" else run_name,
                                                  "applicable": False, "reason": reason}
    assert not (tmp_path / f"data/policies/{run_name}/policy.pt").exists()
    assert (reports / f"curves/{run_name}.tsv").read_text() == "step\tsuccess_mean\n"

    (reports / "labels").mkdir()
    (reports / "labels/faucet-close-window-open-similarity.json").write_text(json.dumps({"applicable": False, "reason": reason}))
    (reports / "eval/control-window-open.json").write_text(json.dumps({"success": [0.5, 0.5]}))
    (reports / "eval/ground-truth-window-open.json").write_text(json.dumps({"success": [0.5, 1.0]}))
    text = build_report(parse_config(tiny_params(columns=[column])), reports, {"table1_main": {"rows": {}}})
    assert f"n/a: {reason}" in text and "Missing" not in text
