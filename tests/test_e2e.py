"""End to end: `dvc repro` of the whole DAG on a tiny profile in a temporary copy of the repo."""

from __future__ import annotations

import json

import pytest
import yaml

from pipeline.config import load_config
from tests.test_dvc_foundation import copy_repo, run


def tiny_profile(path) -> None:
    """Shrink every budget of the quick profile; the DAG and the methods stay the same."""
    p = yaml.safe_load(path.read_text())
    p["source"]["segment_length"] = 20
    p["target"].update(episode_length=60, segment_length=20, num_segments=40)
    p["target"]["scripted"].update(episodes_per_level=1, random_episodes=1)
    p["labels"]["num_labels"] = 12
    p["pt"].update(embed_dim=16, pref_attn_dim=16, epochs=2)
    p["iql"].update(hidden=[32, 32], steps=20, eval_interval=10, batch_size=32)
    p["eval"].update(episodes=2, curve_episodes=1, num_envs=2, episode_length=60)
    p["video"]["enabled"] = False
    for run_ in p["runs"].values():
        run_["seeds"] = 2
    p["control"]["seeds"] = 2
    path.write_text(yaml.safe_dump(p, sort_keys=False))


@pytest.mark.slow
def test_tiny_dvc_repro_end_to_end(repo_root, tmp_path):
    repo = copy_repo(repo_root, tmp_path / "repo")
    tiny_profile(repo / "params.yaml")
    cfg = load_config(repo / "params.yaml")
    run(["dvc", "repro"], repo)

    for name in cfg.runs:
        assert (repo / f"data/rewards/{name}/rewards.zarr").is_dir()
        assert (repo / f"data/policies/{name}/policy.pt").is_file()
        metrics = json.loads((repo / f"reports/eval/{name}.json").read_text())
        assert len(metrics["success"]) == 2 and 0.0 <= metrics["success_mean"] <= 1.0
        assert json.loads((repo / f"reports/rewards/{name}.json").read_text())
    for target in cfg.targets:
        assert (repo / f"reports/eval/control-{target}.json").is_file()
    for method in cfg.labels.methods:
        label_metrics = json.loads((repo / f"reports/labels/faucet-close-window-open-{method}.json").read_text())
        assert label_metrics["num_labels"] == 12
    report = (repo / "reports/results.md").read_text()
    assert "faucet-close->window-open" in report and "RPT+CPA" in report and "Missing" not in report

    shown = json.loads(run(["dvc", "metrics", "show", "--json"], repo))
    assert shown, "dvc metrics show found no metrics"

    # an RPT parameter invalidates the RPT run and what depends on it, never the PT runs
    status = run(["dvc", "status", "--json"], repo)
    assert json.loads(status) == {}, f"pipeline not up to date after repro: {status}"
    p = yaml.safe_load((repo / "params.yaml").read_text())
    p["rpt"]["lambda"] = 0.3
    (repo / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    stale = set(json.loads(run(["dvc", "status", "--json"], repo)))
    rpt_runs = {n for n, r in cfg.runs.items() if r.reward == "rpt"}
    assert {f"reward@{n}" for n in rpt_runs} <= stale
    assert not {s for s in stale if s.startswith("reward@") and s.split("@")[1] not in rpt_runs}
    assert not {s for s in stale if s.startswith(("labels@", "source@", "target@", "control@"))}
