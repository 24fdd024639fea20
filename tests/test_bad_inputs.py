"""Bad input gets one clear line and exit code 2, and nothing is accepted silently (issue 12, part 5).

Each case runs a real ``pearl`` sub-command (typer's CliRunner, in process) on tiny real stores, or
on a copy of one damaged on purpose, and asserts exit code 2, no traceback, and a message that
names the key, file or field. The copies are written past the writer's own checks, since
``write_store`` refuses exactly these arrays.
"""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pipeline import artifacts
from pipeline.artifacts import read_store, write_store
from pipeline.profiles import merge_params
from stages.cli import app
from tests.conftest import tiny_params

SOURCE, TARGET = "faucet-close", "window-open"
NUM_LABELS = 12
runner = CliRunner()


def pearl(*args):
    return runner.invoke(app, [str(a) for a in args])


def write_params(path: Path, **overrides) -> Path:
    """The tiny quick-profile params (tests/conftest.py) with ``overrides`` merged in, as a file."""
    params = tiny_params(labels={"num_labels": NUM_LABELS}, iql={"steps": 2, "eval_interval": 2},
                         eval={"episodes": 1, "curve_episodes": 1, "num_envs": 1, "episode_length": 10},
                         video={"enabled": False})
    path.write_text(yaml.safe_dump(merge_params(params, overrides), sort_keys=False))
    return path


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """A tiny real source (M=4, H=20), target (3 episodes of 60 steps, 30 segments) and a scripted
    label set of 12 pairs on it, made by the real commands."""
    root = tmp_path_factory.mktemp("bad-inputs")
    params = write_params(root / "params.yaml")
    for kind, task in (("source", SOURCE), ("target", TARGET)):
        result = pearl(kind, task, "--out", root / f"{kind}.zarr", "--params", params)
        assert result.exit_code == 0, result.output
    result = pearl("labels", SOURCE, TARGET, "scripted", "--source-store", root / "source.zarr", "--target-store",
                   root / "target.zarr", "--out", root / "labels.zarr", "--metrics", root / "labels.json", "--params", params)
    assert result.exit_code == 0, result.output
    return root


def damaged_copy(src: Path, dst: Path, kind: str, change: Callable[[dict, dict], None]) -> Path:
    """A copy of a valid store with ``change(arrays, attrs)`` applied, written without validation."""
    store = read_store(src, kind)
    arrays = dict(store.arrays)
    attrs = {k: v for k, v in store.attrs.items() if k not in ("kind", "schema_version", "arrays")}
    change(arrays, attrs)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(artifacts, "validate", lambda *args, **kwargs: None)
        write_store(dst, kind, arrays, attrs)
    return dst


def robomimic_file(path: Path, nan_at: str | None = None, demos: int = 2, steps: int = 8) -> Path:
    """A small low_dim.hdf5 of Lift in Robomimic's layout (49-dim observations, 7-dim actions)."""
    dims = {"object": 10, "robot0_joint_pos": 7, "robot0_joint_pos_cos": 7, "robot0_joint_pos_sin": 7,
            "robot0_joint_vel": 7, "robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2,
            "robot0_gripper_qvel": 2}
    with h5py.File(path, "w") as f:
        f.create_group("data").attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1})
        for i in range(demos):
            g = f.create_group(f"data/demo_{i}")
            for key, dim in dims.items():
                values = np.random.default_rng(i).normal(size=(steps, dim))
                if nan_at == f"obs/{key}":
                    values[steps // 2, 0] = np.nan
                g.create_dataset(f"obs/{key}", data=values)
            g.create_dataset("actions", data=np.zeros((steps, 7)))
            g.create_dataset("rewards", data=np.r_[np.zeros(steps - 1), 1.0])
            g.create_dataset("dones", data=np.r_[np.zeros(steps - 1), 1])
    return path


def robomimic_params(root: Path, hdf5: Path, **robomimic) -> Path:
    return write_params(root / "params-robomimic.yaml", targets=["lift-mh"], robomimic={
        "collector": "robomimic_hdf5", "hdf5_paths": {"lift": str(hdf5)}, "oracle": "sparse",
        "segment_length": 4, "num_segments": 6, **robomimic})


@dataclass(frozen=True)
class Case:
    """One bad input: ``args(tiny, tmp)`` is the pearl command line; ``names`` must appear in its output."""

    args: Callable[[Path, Path], list]
    names: tuple[str, ...]
    absent: tuple[str, ...] = ()


def labels_cmd(tiny: Path, tmp: Path, params: Path | None = None, target: Path | None = None) -> list:
    return ["labels", SOURCE, TARGET, "scripted", "--source-store", tiny / "source.zarr",
            "--target-store", target or tiny / "target.zarr", "--out", tmp / "l.zarr", "--metrics", tmp / "l.json",
            "--params", params or tiny / "params.yaml"]


def reward_cmd(tiny: Path, tmp: Path, params: Path | None = None, labels: Path | None = None,
               target: Path | None = None) -> list:
    return ["reward", "--labels", labels or tiny / "labels.zarr", "--target", target or tiny / "target.zarr",
            "--model", "pt", "--num-seeds", 1, "--out", tmp / "rewards", "--metrics", tmp / "r.json",
            "--params", params or tiny / "params.yaml"]


def ipl_cmd(tiny: Path, tmp: Path, target: Path) -> list:
    return ["ipl", "--labels", tiny / "labels.zarr", "--target", target, "--num-seeds", 1, "--out", tmp / "ipl",
            "--curves", tmp / "ipl.tsv", "--params", tiny / "params.yaml"]


def policy_cmd(tiny: Path, tmp: Path, target: Path) -> list:
    return ["policy", "--target", target, "--rewards", "constant", "--num-seeds", 1, "--out", tmp / "policy",
            "--curves", tmp / "curve.tsv", "--params", tiny / "params.yaml"]


def target_cmd(tmp: Path, params: Path, task: str = TARGET) -> list:
    return ["target", task, "--out", tmp / "t.zarr", "--params", params]


def narrower(arrays: dict, attrs: dict) -> None:
    arrays["observations"] = arrays["observations"][:, :-1]


def wider(arrays: dict, attrs: dict) -> None:
    arrays["observations"] = np.concatenate([arrays["observations"], arrays["observations"][:, :1]], axis=1)


def other_env_dims(arrays: dict, attrs: dict) -> None:
    narrower(arrays, attrs)
    attrs["obs_dim"] -= 1  # consistent with the arrays, but not the window-open environment's 39


def set_first(name: str, value) -> Callable[[dict, dict], None]:
    def change(arrays: dict, attrs: dict) -> None:
        arrays[name] = arrays[name].copy()
        arrays[name][0] = value
    return change


def shifted_observations(arrays: dict, attrs: dict) -> None:
    arrays["observations"] = arrays["observations"] + np.float32(0.01)  # same shapes and segments, other data


def damaged_target(change, name: str) -> Callable[[Path, Path], Path]:
    return lambda tiny, tmp: damaged_copy(tiny / "target.zarr", tmp / f"{name}.zarr", "target", change)


def policy_file(tmp: Path, data: bytes) -> Path:
    (tmp / "run").mkdir()
    (tmp / "run" / "policy.pt").write_bytes(data)
    return tmp / "run"


def truncated_checkpoint() -> bytes:
    import torch

    buffer = io.BytesIO()
    torch.save({"state": {"w": torch.zeros(4096)}, "cfg": {}, "seeds": [0], "meta": {}}, buffer)
    return buffer.getvalue()[: len(buffer.getvalue()) // 2]


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def truncated_hdf5(tmp: Path) -> Path:
    path = robomimic_file(tmp / "cut.hdf5")
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return path


CASES = {
    # ---- config: silent or a deep traceback before
    "pt.betas out of range": Case(
        lambda tiny, tmp: reward_cmd(tiny, tmp, write_params(tmp / "p.yaml", pt={"betas": [0.9, 1.5]})),
        ("pt.betas", "[0, 1)")),
    "pt.lr NaN": Case(
        lambda tiny, tmp: reward_cmd(tiny, tmp, write_params(tmp / "p.yaml", pt={"lr": float("nan")})),
        ("pt.lr", "finite"), absent=("less than",)),
    "cpa.epsilon inf": Case(
        lambda tiny, tmp: labels_cmd(tiny, tmp, write_params(tmp / "p.yaml", cpa={"epsilon": float("inf")})),
        ("cpa.epsilon", "finite")),
    "labels.num_labels too few for the hold-out": Case(
        lambda tiny, tmp: labels_cmd(tiny, tmp, write_params(tmp / "p.yaml", labels={"num_labels": 1})),
        ("labels.num_labels = 1", "pt.holdout_fraction")),
    "labels.num_labels_by_target key not a target": Case(
        lambda tiny, tmp: labels_cmd(tiny, tmp, write_params(tmp / "p.yaml", labels={"num_labels_by_target": {"door-close": 50}})),
        ("labels.num_labels_by_target.door-close", "targets")),
    "target.num_segments above the distinct windows": Case(
        lambda tiny, tmp: target_cmd(tmp, write_params(tmp / "p.yaml", target={"collector": "scripted", "num_segments": 500})),
        ("num_segments=500", "123 distinct 20-step windows")),
    "target.num_segments above a curriculum session's windows": Case(
        lambda tiny, tmp: target_cmd(tmp, write_params(tmp / "p.yaml", target={"collector": "curriculum", "num_segments": 500})),
        ("num_segments=500", "250 segments per session", "82 distinct 20-step windows")),
    # ---- labels stage
    "labels.num_labels above the distinct pairs": Case(
        lambda tiny, tmp: labels_cmd(tiny, tmp, write_params(tmp / "p.yaml", labels={"num_labels": 1000})),
        ("labels.num_labels = 1000", "435 distinct pairs")),
    "observations narrower than obs_dim": Case(
        lambda tiny, tmp: labels_cmd(tiny, tmp, target=damaged_target(narrower, "narrow")(tiny, tmp)),
        ("narrow.zarr", "'observations' is 38 wide", "obs_dim = 39")),
    "observations wider than obs_dim": Case(
        lambda tiny, tmp: labels_cmd(tiny, tmp, target=damaged_target(wider, "wide")(tiny, tmp)),
        ("wide.zarr", "'observations' is 40 wide", "obs_dim = 39")),
    "negative segment_start": Case(
        lambda tiny, tmp: labels_cmd(tiny, tmp, target=damaged_target(set_first("segment_start", -3), "neg")(tiny, tmp)),
        ("neg.zarr", "segment_start holds -3")),
    "segment crossing episodes": Case(  # episode 0 is steps 0-59: a 20-step segment from 50 ends in episode 1
        lambda tiny, tmp: labels_cmd(tiny, tmp, target=damaged_target(set_first("segment_start", 50), "cross")(tiny, tmp)),
        ("cross.zarr", "cross an episode boundary", "segment_start 50")),
    # ---- reward and ipl stages
    "label value 2.0": Case(
        lambda tiny, tmp: reward_cmd(tiny, tmp, labels=damaged_copy(tiny / "labels.zarr", tmp / "two.zarr", "labels",
                                                                    set_first("label", 2.0))),
        ("two.zarr", "'label' holds 2.0")),
    "oracle_label value 2.0": Case(
        lambda tiny, tmp: reward_cmd(tiny, tmp, labels=damaged_copy(tiny / "labels.zarr", tmp / "two.zarr", "labels",
                                                                    set_first("oracle_label", 2.0))),
        ("two.zarr", "'oracle_label' holds 2.0")),
    "reward: labels of another target store": Case(
        lambda tiny, tmp: reward_cmd(tiny, tmp, target=damaged_target(shifted_observations, "other")(tiny, tmp)),
        ("labels.zarr", "another target store", "other.zarr")),
    "ipl: labels of another target store": Case(
        lambda tiny, tmp: ipl_cmd(tiny, tmp, damaged_target(shifted_observations, "other")(tiny, tmp)),
        ("labels.zarr", "another target store", "other.zarr")),
    "reward: labels too few for pt.holdout_fraction": Case(  # 12 pairs: 0.99 holds out all 12
        lambda tiny, tmp: reward_cmd(tiny, tmp, write_params(tmp / "p.yaml", labels={"num_labels": 200},
                                                             pt={"holdout_fraction": 0.99})),
        ("labels.zarr", f"{NUM_LABELS} labelled pairs", "pt.holdout_fraction = 0.99")),
    # ---- policy and evaluate stages
    "policy: observations narrower than obs_dim": Case(
        lambda tiny, tmp: policy_cmd(tiny, tmp, damaged_target(narrower, "narrow")(tiny, tmp)),
        ("narrow.zarr", "'observations' is 38 wide")),
    "policy: obs_dim other than the environment's": Case(
        lambda tiny, tmp: policy_cmd(tiny, tmp, damaged_target(other_env_dims, "dims")(tiny, tmp)),
        ("dims.zarr", "obs_dim, action_dim = (38, 4)", "environment has (39, 4)")),
    "policy: two --rewards, one --out": Case(
        lambda tiny, tmp: policy_cmd(tiny, tmp, tiny / "target.zarr") + ["--rewards", "ground-truth"],
        ("2 --rewards need as many --out (1 given)",)),
    "policy: two runs into one --out": Case(
        lambda tiny, tmp: policy_cmd(tiny, tmp, tiny / "target.zarr")
        + ["--rewards", "ground-truth", "--out", tmp / "policy", "--curves", tmp / "other.tsv"],
        ("distinct --out paths",)),
    "evaluate: zero-byte policy.pt": Case(
        lambda tiny, tmp: ["evaluate", "--policy", policy_file(tmp, b""), "--out", tmp / "e.json", "--params", tiny / "params.yaml"],
        ("policy.pt", "0 bytes")),
    "evaluate: truncated policy.pt": Case(
        lambda tiny, tmp: ["evaluate", "--policy", policy_file(tmp, truncated_checkpoint()), "--out", tmp / "e.json",
                           "--params", tiny / "params.yaml"],
        ("policy.pt", "truncated")),
    # ---- Robomimic hdf5 import
    "hdf5: not an HDF5 file": Case(
        lambda tiny, tmp: target_cmd(tmp, robomimic_params(tmp, _write(tmp / "text.hdf5", b"no hdf5 here\n" * 20)), "lift-mh"),
        ("text.hdf5", "not a readable HDF5 file")),
    "hdf5: zero-byte file": Case(
        lambda tiny, tmp: target_cmd(tmp, robomimic_params(tmp, _write(tmp / "empty.hdf5", b"")), "lift-mh"),
        ("empty.hdf5", "not a readable HDF5 file")),
    "hdf5: truncated file": Case(
        lambda tiny, tmp: target_cmd(tmp, robomimic_params(tmp, truncated_hdf5(tmp)), "lift-mh"),
        ("cut.hdf5", "not a readable HDF5 file")),
    "hdf5: NaN in an observation key": Case(
        lambda tiny, tmp: target_cmd(tmp, robomimic_params(tmp, robomimic_file(tmp / "nan.hdf5", nan_at="obs/robot0_eef_pos")),
                                     "lift-mh"),
        ("nan.hdf5", "data/demo_0/obs/robot0_eef_pos contains NaN"), absent=("t.zarr",)),
    "robomimic.num_segments above the distinct windows": Case(  # 2 demos of 8 steps: 2 x 5 windows of 4 steps
        lambda tiny, tmp: target_cmd(tmp, robomimic_params(tmp, robomimic_file(tmp / "ok.hdf5"), num_segments=11), "lift-mh"),
        ("robomimic.num_segments = 11", "10 distinct 4-step windows")),
}


@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_bad_input_is_one_clear_error_naming_it(tiny, tmp_path, case):
    result = pearl(*case.args(tiny, tmp_path))
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output
    for name in case.names:
        assert name in result.output, result.output
    for name in case.absent:
        assert name not in result.output, result.output


def test_the_checks_let_the_tiny_stores_through(tiny, tmp_path):
    """The inputs the cases damage are valid as made: the same commands pass on them."""
    params = robomimic_params(tmp_path, robomimic_file(tmp_path / "ok.hdf5"))
    result = pearl(*target_cmd(tmp_path, params, "lift-mh"))
    assert result.exit_code == 0, result.output
    assert read_store(tmp_path / "t.zarr", "target")["segment_start"].shape == (6,)
    labels = read_store(tiny / "labels.zarr", "labels")
    assert labels.attrs["target_fingerprint"] == artifacts.target_fingerprint(read_store(tiny / "target.zarr", "target"))


def test_no_warnings_on_stderr_of_pearl_commands(tmp_path):
    """robosuite logs five warnings when imported; none reach the user (a command that imports it too)."""
    params = robomimic_params(tmp_path, robomimic_file(tmp_path / "ok.hdf5"))
    for args in (["--help"], ["labels", "--help"], target_cmd(tmp_path, params, "lift-mh")):
        result = subprocess.run([sys.executable, "-m", "stages.cli", *map(str, args)], capture_output=True, text=True,
                                cwd=Path(__file__).parents[1], env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)
        assert result.returncode == 0, result.stderr
        assert "warn" not in result.stderr.lower(), result.stderr
    assert "robosuite-" in read_store(tmp_path / "t.zarr", "target").attrs["env"]  # robosuite was imported


@pytest.mark.slow
def test_unknown_label_method_under_dvc_is_reported_by_our_validator(repo_root, tmp_path):
    """With source and target cached, DVC resolves labels@...-optimal's params before any command
    runs; the validate stage (dvc.yaml) runs first and names labels.methods."""
    from tests.test_dvc_foundation import copy_repo, tiny_params as tiny_dvc_params

    repo = copy_repo(repo_root, tmp_path / "repo")
    tiny_dvc_params(repo / "params.yaml")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def dvc(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["dvc", *args], cwd=repo, capture_output=True, text=True, env=env, timeout=600)

    assert dvc("repro", "validate", "source", "target").returncode == 0
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["labels"]["methods"] = [*params["labels"]["methods"], "optimal"]
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    result = dvc("repro", "labels@faucet-close-window-open-optimal")
    output = result.stdout + result.stderr
    assert result.returncode != 0
    assert "labels.methods" in output and "'optimal'" in output, output
    assert "are missing from" not in output, output
