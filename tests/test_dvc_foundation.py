"""Real DVC runs of the collection stages in a temporary copy of the repository."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.artifacts import read_store

BIN = Path(sys.executable).parent


def run(cmd: list[str], cwd: Path) -> str:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout + proc.stderr


def copy_repo(src: Path, dst: Path) -> Path:
    """The files a fresh clone would have (tracked + untracked-not-ignored), as a new git repo."""
    listed = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], cwd=src, capture_output=True, text=True, check=True
    ).stdout.split()
    for rel in listed:
        if (src / rel).is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src / rel, dst / rel)
    (dst / "dvc.lock").unlink(missing_ok=True)
    run(["git", "init", "-q"], dst)
    run(["git", "-c", "user.email=t@t", "-c", "user.name=t", "add", "-A"], dst)
    run(["git", "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "copy"], dst)
    return dst


def tiny_params(path: Path) -> None:
    params = yaml.safe_load(path.read_text())
    params["source"]["segment_length"] = 20
    params["target"].update(episode_length=60, segment_length=20, num_segments=40)
    params["target"]["scripted"].update(episodes_per_level=1, random_episodes=1)
    params["target"]["curriculum"].update(episodes=4, random_episodes=1, query_every=2, query_window=2)
    for method in ("random_prior", "cpa_rank"):
        params["labels"][method].update(anchor_episodes=2, rollout_length=60)
    path.write_text(yaml.safe_dump(params, sort_keys=False))


@pytest.mark.slow
def test_collection_stages_cache_and_track_only_their_params(repo_root, tmp_path):
    repo = copy_repo(repo_root, tmp_path / "repo")
    tiny_params(repo / "params.yaml")
    run(["dvc", "repro", "source", "target"], repo)
    source = read_store(repo / "data/source/faucet-close.zarr", "source")
    target = read_store(repo / "data/target/window-open.zarr", "target")
    assert source["observations"].shape == (4, 20, 39)
    assert len(target["segment_start"]) == 40
    assert target.attrs["params"]["target"]["num_segments"] == 40

    again = run(["dvc", "repro", "source", "target"], repo)
    assert "didn't change, skipping" in again and "Running stage" not in again

    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["target"]["num_segments"] = 41
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    dry = run(["dvc", "repro", "--dry", "source", "target"], repo)
    assert "Running stage 'target@window-open'" in dry
    assert "Running stage 'source@faucet-close'" not in dry


def test_stage_reports_bad_params_without_traceback(repo_root, tmp_path):
    bad = tmp_path / "params.yaml"
    bad.write_text("source:\n  num_trajectories: one\n")
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    out = tmp_path / "s.zarr"
    proc = subprocess.run(
        ["pearl", "source", "faucet-close", "--params", str(bad), "--out", str(out)],
        capture_output=True, text=True, env=env,
    )
    assert proc.returncode == 2 and "source.num_trajectories = 'one'" in proc.stderr
    assert "Traceback" not in proc.stderr and not out.exists()
    proc = subprocess.run(["pearl", "source", "faucet-clos", "--out", str(out)], capture_output=True, text=True, env=env, cwd=repo_root)
    assert proc.returncode == 2 and "unknown task 'faucet-clos'; Robomimic tasks: " in proc.stderr
