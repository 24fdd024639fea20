"""Atomic outputs (pipeline/atomic.py): a kill at each dangerous point of the policy, reward and
evaluate writers leaves the previous output whole (same bytes, loadable); a rerun then succeeds and
leaves no temporary sibling behind. The kills are injected (``PEARL_FAULT=<event>:<output>``: the
process SIGKILLs itself there), not left to timing. Every run is the real ``pearl`` command in a
subprocess, on tiny real stores, with a scratch folder as its working directory."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.artifacts import read_store, target_fingerprint, write_store
from pipeline.atomic import atomic_dir, atomic_file, atomic_write_text, clean_leftovers, sweep_leftovers
from pipeline.collect.scripted import collect_scripted
from tests.conftest import oracle_pairs, tiny_config, tiny_params

PEARL = str(Path(sys.executable).with_name("pearl"))
KILLED = -signal.SIGKILL
REWARD = {"pt": {"embed_dim": 16, "num_heads": 2, "pref_attn_dim": 8, "epochs": 3, "batch_size": 32,
                 "relabel_batch": 64, "threads": 1}}
POLICY = {"iql": {"hidden": [16], "steps": 4, "eval_interval": 2, "batch_size": 8, "threads": 1},
          "eval": {"episodes": 2, "curve_episodes": 1, "num_envs": 2, "episode_length": 20},
          "video": {"enabled": False}}


def pearl(cwd: Path, *args: str, fault: str | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PEARL_FAULT"}
    env["OMP_NUM_THREADS"] = "1"
    if fault:
        env["PEARL_FAULT"] = fault
    return subprocess.run([PEARL, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def ok(result: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert result.returncode == 0, result.stdout + result.stderr
    return result


def snapshot(path: Path) -> dict[str, str]:
    """sha256 of every file of a file or folder output, by relative path."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    return {str(p.relative_to(path.parent)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}


def leftovers(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob(".*") if ".tmp" in p.name or ".old" in p.name)


def write_params(path: Path, **overrides) -> Path:
    path.write_text(yaml.safe_dump(tiny_params(**{**REWARD, **POLICY, **overrides})))
    return path


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A scratch project: a tiny window-open target store, 40 scripted labels on it, params."""
    root = tmp_path_factory.mktemp("atomic")
    arrays, attrs = collect_scripted("window-open", tiny_config().target, seed=0)
    target = read_store(write_store(root / "data/target/window-open.zarr", "target", arrays, attrs), "target")
    first, second, oracle = oracle_pairs(target, 40)
    write_store(root / "data/labels/l.zarr", "labels", {
        "first": first, "second": second, "label": oracle, "raw_score": oracle, "oracle_label": oracle},
        {"method": "scripted", "source_task": "faucet-close", "target_task": "window-open",
         "target_fingerprint": target_fingerprint(target)})
    write_params(root / "params.yaml")
    write_params(root / "other.yaml", pt={**REWARD["pt"], "epochs": 4}, eval={**POLICY["eval"], "episodes": 3})
    return root


def reward(work: Path, params: str = "params.yaml", fault: str | None = None) -> subprocess.CompletedProcess:
    return pearl(work, "reward", "--labels", "data/labels/l.zarr", "--target", "data/target/window-open.zarr",
                 "--num-seeds", "2", "--out", "data/rewards/run", "--metrics", "reports/rewards/run.json",
                 "--params", params, fault=fault)


def policy(work: Path, seeds: str = "0,2", fault: str | None = None) -> subprocess.CompletedProcess:
    return pearl(work, "policy", "--target", "data/target/window-open.zarr", "--rewards", "ground-truth",
                 "--seeds", seeds, "--out", "data/policies/run", "--curves", "reports/curves/run.tsv", fault=fault)


def evaluate(work: Path, params: str = "params.yaml", policy_dir: str = "data/policies/run",
             fault: str | None = None) -> subprocess.CompletedProcess:
    return pearl(work, "evaluate", "--policy", policy_dir, "--out", "reports/eval/run.json", "--params", params, fault=fault)


def _reward_folder_is_one_run(folder: Path, epochs: int) -> None:
    """Checkpoints and rewards of the folder come from the same run (the issue's mixed folder had
    checkpoints of epochs 6 beside rewards of epochs 5)."""
    import torch

    store = read_store(folder / "rewards.zarr", "rewards")
    assert store.attrs["params"]["pt"]["epochs"] == epochs and len(store.attrs["history"]) == epochs
    for seed in store["seeds"]:
        blob = torch.load(folder / f"seed{seed}.pt", weights_only=True)
        assert blob["extra"]["params"]["pt"]["epochs"] == epochs
    assert sorted(p.name for p in folder.iterdir()) == sorted([f"seed{s}.pt" for s in store["seeds"]] + ["rewards.zarr"])


# the case (killed between checkpoints and relabelling), a cut checkpoint, a complete
# rewards store inside the unfinished folder, and the folder swap cut between its two renames
@pytest.mark.parametrize("fault", ["reward-checkpoints:run", "writing:seed1.pt", "built:rewards.zarr", "swapping:run"])
def test_killed_reward_stage_keeps_the_previous_run_whole(work, fault):
    folder = work / "data/rewards/run"
    if not folder.exists():
        ok(reward(work))
    before = snapshot(folder)
    assert reward(work, "other.yaml", fault=fault).returncode == KILLED
    if fault.startswith("swapping"):  # parked beside; the next command puts it back before any work
        assert not folder.exists() and leftovers(work)
        sweep_leftovers(work / "data", work / "reports")
    assert snapshot(folder) == before
    _reward_folder_is_one_run(folder, epochs=3)


def test_reward_rerun_after_a_kill_succeeds_and_leaves_nothing_behind(work):
    assert reward(work, "other.yaml", fault="reward-checkpoints:run").returncode == KILLED
    assert leftovers(work)
    ok(reward(work, "other.yaml"))
    _reward_folder_is_one_run(work / "data/rewards/run", epochs=4)
    assert leftovers(work) == []
    ok(reward(work))  # back to the fixture's run for the other tests
    _reward_folder_is_one_run(work / "data/rewards/run", epochs=3)


@pytest.mark.parametrize("fault", ["writing:policy.pt", "built:run", "swapping:run"])
def test_killed_policy_stage_keeps_the_previous_policy_whole(work, fault):
    from pipeline.runners.policy_folder import read_policy

    folder = work / "data/policies/run"
    if not folder.exists():
        ok(policy(work))
    before = snapshot(folder)
    assert policy(work, seeds="1", fault=fault).returncode == KILLED
    if fault.startswith("swapping"):
        assert not folder.exists()
        sweep_leftovers(work / "data", work / "reports")
    assert snapshot(folder) == before
    model, _ = read_policy(folder)
    assert model.seeds == [0, 2]


def test_policy_rerun_after_a_kill_succeeds_and_leaves_nothing_behind(work):
    from pipeline.runners.policy_folder import read_policy

    ok(policy(work))
    assert policy(work, seeds="1", fault="writing:policy.pt").returncode == KILLED
    assert leftovers(work)
    ok(policy(work, seeds="1"))
    assert read_policy(work / "data/policies/run")[0].seeds == [1] and leftovers(work) == []
    ok(policy(work))


@pytest.mark.parametrize("fault", ["writing:run.json", "built:run.json"])
def test_killed_evaluate_keeps_the_previous_metrics_whole(work, fault):
    if not (work / "data/policies/run").exists():
        ok(policy(work))
    metrics = work / "reports/eval/run.json"
    ok(evaluate(work))
    before = metrics.read_bytes()
    assert evaluate(work, "other.yaml", fault=fault).returncode == KILLED
    assert metrics.read_bytes() == before and leftovers(work)
    ok(evaluate(work, "other.yaml"))
    assert metrics.read_bytes() != before and leftovers(work) == []


def test_any_stage_start_removes_what_a_killed_stage_left(work):
    """DVC may later serve the killed stage from its run cache and never rerun it: the next
    command that starts, whichever it is, removes the leftovers and puts back a parked folder."""
    ok(policy(work))
    before = snapshot(work / "data/policies/run")
    assert policy(work, seeds="1", fault="swapping:run").returncode == KILLED
    assert not (work / "data/policies/run").exists() and leftovers(work)
    ok(reward(work))  # another stage
    assert snapshot(work / "data/policies/run") == before and leftovers(work) == []
    assert reward(work, "other.yaml", fault="reward-checkpoints:run").returncode == KILLED
    assert leftovers(work)
    ok(evaluate(work))  # another stage
    assert leftovers(work) == []


@pytest.mark.parametrize("damage", ["empty", "truncated"])
def test_a_damaged_policy_is_one_line_naming_the_file(work, tmp_path, damage):
    if not (work / "data/policies/run").exists():
        ok(policy(work))
    broken = tmp_path / "broken-run"
    broken.mkdir()
    data = (work / "data/policies/run/policy.pt").read_bytes()
    (broken / "policy.pt").write_bytes(b"" if damage == "empty" else data[: len(data) // 2])
    result = evaluate(work, policy_dir=str(broken))
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(broken / "policy.pt") in lines[0] and "unreadable checkpoint" in lines[0]
    assert "Traceback" not in result.stderr and "Aborted" not in result.stderr + result.stdout


# ------------------------------------------------------------------ the helpers themselves


def test_a_failed_build_keeps_the_previous_folder(tmp_path):
    out = tmp_path / "out"
    with atomic_dir(out) as building:
        (building / "a").write_text("old")
    with pytest.raises(RuntimeError), atomic_dir(out) as building:
        (building / "a").write_text("new")
        raise RuntimeError("writer failed")
    assert (out / "a").read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_cleaning_spares_a_live_writer_and_removes_legacy_and_dead_ones(tmp_path):
    out = tmp_path / "x.json"
    atomic_write_text(out, "1")
    dead = tmp_path / ".x.json.tmp-999999999-1-abcdef.json"
    reused = tmp_path / f".x.json.tmp-{os.getpid()}-1-abcdef.json"  # this pid, another start time
    legacy = tmp_path / ".x.json.tmp"
    for p in (dead, reused, legacy):
        p.write_text("partial")
    with atomic_file(out) as live:  # a writer of this very process is alive
        live.write_text("2")
        clean_leftovers(out)
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["x.json", live.name])
    assert out.read_text() == "2" and sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_formats_chosen_by_suffix_survive_the_temporary_name(tmp_path):
    """GIF (imageio) and PNG (matplotlib) writers pick the format from the file name: the
    temporary sibling keeps the output's suffix."""
    from PIL import Image

    from pipeline.video import write_video

    frames = [np.full((8, 8, 3), v, dtype=np.uint8) for v in (0, 128, 255)]
    write_video(frames, tmp_path / "v.gif", fps=5)
    with Image.open(tmp_path / "v.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames == 3
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(1, 1))
    with atomic_file(tmp_path / "p.png") as tmp:  # as pipeline/report.py and pipeline/studies.py save plots
        fig.savefig(tmp)
    plt.close(fig)
    with Image.open(tmp_path / "p.png") as png:
        assert png.format == "PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.png", "v.gif"]
