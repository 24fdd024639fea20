"""Vectorised evaluation on the real simulator: seeded, deterministic, independent of the pool width."""

from __future__ import annotations

import json

import numpy as np
import pytest
from metaworld.policies import SawyerWindowOpenV3Policy

from pipeline.config import ConfigError
from pipeline.envs.metaworld import MetaWorldEnv
from pipeline.evaluate import EnvPool, evaluate_policies, uniform_random_batch_policy, write_curve
from tests.conftest import tiny_config, tiny_params

TASK = "window-open"
# the window-open expert reads only the hand and window positions, which the goal-hidden
# observation keeps; it succeeds after 80-95 steps, so a 90-step episode sometimes fails
SHORT = 90


def expert_batch_policy(gains: list[float]):
    """Seed s plays the scripted expert with its action scaled by ``gains[s]`` (0 = stand still)."""
    expert = SawyerWindowOpenV3Policy()

    def policy(obs: np.ndarray) -> np.ndarray:
        actions = np.zeros((*obs.shape[:2], 4), dtype=np.float32)
        for s, gain in enumerate(gains):
            for m in range(obs.shape[1]):
                actions[s, m] = gain * np.clip(expert.get_action(obs[s, m].astype(np.float64)), -1, 1)
        return actions

    return policy


def test_reseeded_env_equals_fresh_env():
    pool = EnvPool(TASK, size=1, episode_length=SHORT)
    pool.start(0, 123)
    for _ in range(20):
        pool.envs[0].step(np.ones(4, np.float32))
    again = pool.start(0, 7)
    fresh = MetaWorldEnv(TASK, seed=7).reset()
    np.testing.assert_array_equal(again, fresh)
    assert not np.array_equal(pool.start(0, 8), fresh), "different seeds should place the window differently"


def test_evaluation_is_deterministic_and_pool_independent():
    policy = expert_batch_policy([1.0, 0.0])
    wide = EnvPool(TASK, 5, SHORT)  # evaluated twice: a reused pool must give the same result
    runs = [evaluate_policies(policy, 2, 6, pool, env_seed=0) for pool in (EnvPool(TASK, 2, SHORT), wide, wide)]
    for other in runs[1:]:
        np.testing.assert_array_equal(runs[0].success, other.success)
        np.testing.assert_array_equal(runs[0].steps, other.steps)
    success = runs[0].success
    assert 0 < success[0].sum() < 6, f"expert on 90-step episodes should sometimes fail: {success[0]}"
    assert not success[1].any(), "a policy that never moves cannot open the window"
    assert (runs[0].steps[0][success[0]] < SHORT).all()  # episodes stop at their first success


def test_worker_processes_give_the_in_process_result():
    policy = expert_batch_policy([1.0, 0.5])
    local = evaluate_policies(policy, 2, 6, EnvPool(TASK, 3, SHORT), env_seed=0)
    pool = EnvPool(TASK, 3, SHORT, workers=2)
    try:
        assert sorted(pool.envs) == [0, 2] and (pool.obs_dim, pool.action_dim) == (39, 4)  # slot 1: the worker's
        for _ in range(2):  # a reused worker pool too
            spread = evaluate_policies(policy, 2, 6, pool, env_seed=0)
            np.testing.assert_array_equal(local.success, spread.success)
            np.testing.assert_array_equal(local.steps, spread.steps)
            np.testing.assert_array_equal(local.returns, spread.returns)
    finally:
        pool.close()
    assert local.success[0].any(), "the expert should succeed somewhere, or the comparison says little"


def test_a_failing_environment_worker_names_the_failure():
    from pipeline.env_workers import EnvWorkerError

    pool = EnvPool(TASK, 2, SHORT, workers=2)
    try:
        with pytest.raises(EnvWorkerError, match="an environment worker failed"):
            pool.step_many({1: np.ones(3, np.float32)})  # the worker's slot: a 3-dim action for a 4-dim env
    finally:
        pool.close()


def test_random_policy_fails_and_summary_fields():
    result = evaluate_policies(uniform_random_batch_policy(4, seed=0), 3, 2, EnvPool(TASK, 3, 60), env_seed=0)
    summary = result.summary()
    assert summary["success"] == [0.0, 0.0, 0.0] and summary["episodes_per_seed"] == 2
    assert summary["success_mean"] == 0.0 and summary["success_std"] == 0.0


def test_curve_files(tmp_path):
    curve = [{"step": 10, "success": [0.0, 0.5], "actor_loss": [1.0, 2.0]}, {"step": 20, "success": [1.0, 0.5], "actor_loss": [0.5, 0.5]}]
    tsv, js = write_curve(curve, [3, 4], tmp_path / "c.tsv")
    lines = tsv.read_text().splitlines()
    assert lines[0].split("\t") == ["step", "success_seed3", "success_seed4", "success_mean"]
    assert lines[2].split("\t") == ["20", "1.0000", "0.5000", "0.7500"]
    rows = json.loads(js.read_text())
    assert rows[0]["success_mean"] == 0.25 and rows[0]["actor_loss_mean"] == 1.5


VIDEO_THEN_EXIT = """
import sys
from pathlib import Path
from pipeline.evaluate import uniform_random_batch_policy
from pipeline.video import record_video
from tests.conftest import tiny_config
cfg = tiny_config(video={"episodes": 1, "frame_every": 15, "size": 32, "fps": 5}).video
record_video(uniform_random_batch_policy(4, 0), 1, "window-open", 0, 30, cfg, Path(sys.argv[1]))
"""


@pytest.mark.render
def test_a_process_that_rendered_exits_without_renderer_errors(tmp_path, repo_root):
    """MUJOCO_GL unset, as under `make run`: the video module picks the backend, and the renderer
    it built is freed before shutdown (PyOpenGL once kept it alive to a failing ``__del__``)."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"} | {"PYTHONPATH": str(repo_root)}
    proc = subprocess.run([sys.executable, "-c", VIDEO_THEN_EXIT, str(tmp_path / "v.gif")], cwd=repo_root, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (tmp_path / "v.gif").exists()
    assert "Exception ignored" not in proc.stderr, proc.stderr[-2000:]


@pytest.mark.render
def test_video_gif(tmp_path):
    from PIL import Image

    from pipeline.video import record_video

    cfg = tiny_config(video={"episodes": 1, "frame_every": 15, "size": 64, "fps": 5}).video
    info = record_video(expert_batch_policy([0.0, 1.0]), 2, TASK, 0, 45, cfg.model_copy(update={"seed_index": 1}), tmp_path / "v.gif")
    with Image.open(tmp_path / "v.gif") as gif:
        assert gif.n_frames == info["frames"] == 3 and gif.size == (64, 64)
    with pytest.raises(ValueError, match="seed_index"):
        record_video(expert_batch_policy([1.0]), 1, TASK, 0, 45, cfg.model_copy(update={"seed_index": 1}), tmp_path / "w.gif")


@pytest.mark.render
def test_metaworld_frames_follow_camera_and_size():
    """video.size and video.camera take effect (gymnasium's renderer once ignored both: 480 x 480 from
    the free camera), and the corner camera, whose up axis points at the floor, comes out upright."""
    env = MetaWorldEnv(TASK, seed=0, max_steps=5)
    try:
        env.reset()
        corner, top = env.render("corner", 96), env.render("topview", 64)
        assert corner.shape == (96, 96, 3) and top.shape == (64, 64, 3)
        for frame in (corner, top):  # the second renderer too: the first one's GL context was freed
            assert frame.reshape(-1, 3).std(axis=0).max() > 10, "a frame of one colour: nothing was rendered"
        # upright, the red Sawyer arm reaches in from the top right of the corner view (upside down: bottom left)
        rows, cols = np.nonzero((corner[..., 0] > 120) & (corner[..., 1] < 60) & (corner[..., 2] < 60))
        assert len(rows) > 50 and rows.mean() < 48 < cols.mean(), "corner frame looks upside down"
        with pytest.raises(ValueError, match="video.camera: 'no-such-camera'.*corner"):
            env.render("no-such-camera", 32)
    finally:
        env.close()


def test_eval_config_bounds():
    with pytest.raises(ConfigError, match="eval.episode_length = 501"):
        tiny_config(eval={"episode_length": 501})


def test_policy_and_evaluate_stages(tmp_path):
    """`pearl policy` then `pearl evaluate` on a tiny real store: files, curve rows, metrics fields."""
    import yaml
    from typer.testing import CliRunner

    from pipeline.artifacts import write_store
    from pipeline.collect.scripted import collect_scripted
    from stages.cli import app
    cfg = tiny_config()
    arrays, attrs = collect_scripted(TASK, cfg.target, seed=0)
    target = write_store(tmp_path / "t.zarr", "target", arrays, attrs)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(tiny_params(
        iql={"hidden": [16], "steps": 6, "eval_interval": 3, "batch_size": 8},
        eval={"episodes": 2, "curve_episodes": 1, "num_envs": 2, "episode_length": 20},
        video={"enabled": False},
    )))
    run, curves, metrics = tmp_path / "policy" / "gt-run", tmp_path / "curve.tsv", tmp_path / "eval.json"
    runner = CliRunner()
    res = runner.invoke(app, ["policy", "--target", str(target), "--rewards", "ground-truth", "--seeds", "0,2",
                              "--out", str(run), "--curves", str(curves), "--params", str(params)])
    assert res.exit_code == 0, res.output
    assert (run / "policy.pt").is_file() and json.loads((run / "train.json").read_text())["seeds"] == [0, 2]
    assert [line.split("\t")[0] for line in curves.read_text().splitlines()] == ["step", "3", "6"]
    res = runner.invoke(app, ["evaluate", "--policy", str(run), "--out", str(metrics), "--params", str(params)])
    assert res.exit_code == 0, res.output
    out = json.loads(metrics.read_text())
    assert out["run"] == "gt-run" and out["seeds"] == [0, 2] and len(out["success"]) == 2
    assert out["episodes_per_seed"] == 2 and "video" not in out
    bad = runner.invoke(app, ["policy", "--target", str(target), "--rewards", "constant", "--seeds", "1,1",
                              "--out", str(run), "--params", str(params)])
    assert bad.exit_code != 0 and "distinct" in bad.output
