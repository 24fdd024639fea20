"""Rollout videos on a Robomimic task: robosuite's Lift rendered off-screen through MuJoCo (osmesa on CPU)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from pipeline.envs.robomimic import RobomimicEnv
from pipeline.video import record_video, rollout_frames
from tests.conftest import tiny_config

TASK = "lift-mh"


def zero_policy(obs: np.ndarray) -> np.ndarray:
    return np.zeros((*obs.shape[:2], 7), dtype=np.float32)


@pytest.mark.render
def test_lift_video_frames_and_gif(tmp_path):
    cfg = tiny_config(video={"episodes": 1, "frame_every": 5, "size": 64, "fps": 5}).video
    frames, successes = rollout_frames(zero_policy, 0, 1, TASK, 0, 20, cfg)
    assert len(frames) == 4 and successes == [False], "a still arm cannot lift the cube"
    for frame in frames:
        assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8
        assert frame.reshape(-1, 3).std(axis=0).max() > 10, "a frame of one colour: nothing was rendered"
    # agentview looks at the table from the front: the bright table fills the bottom of an upright frame
    gray = frames[0].mean(axis=2)
    assert gray[-16:].mean() > gray[:16].mean() + 20, "frame looks upside down"

    info = record_video(zero_policy, 1, TASK, 0, 20, cfg, tmp_path / "lift.gif")
    with Image.open(tmp_path / "lift.gif") as gif:
        assert gif.n_frames == info["frames"] == 4 and gif.size == (64, 64)
    assert info["episode_success"] == [False]


@pytest.mark.render
def test_render_is_lazy_and_names_cameras():
    env = RobomimicEnv(TASK, seed=0, max_steps=5)
    try:
        env.reset()
        env.step(np.zeros(7))
        assert env._renderer is None, "runs without video must not build a renderer"
        first = env.render("agentview", 32)
        env.reset()  # robosuite rebuilds its model on reset: the renderer must follow it
        again = env.render("agentview", 32)
        assert first.shape == again.shape == (32, 32, 3)
        with pytest.raises(ValueError, match="agentview"):
            env.render("no-such-camera", 32)
    finally:
        env.close()


def test_render_tests_skip_with_the_reason_when_osmesa_is_missing(repo_root):
    """A machine without libOSMesa (simulated: the check looks for a library that does not exist)
    skips every render test, printing why and how to install it, and fails none."""
    import os
    import subprocess
    import sys

    render_tests = ["tests/test_evaluate.py::test_video_gif", "tests/test_video_robomimic.py::test_lift_video_frames_and_gif",
                    "tests/test_video_robomimic.py::test_render_is_lazy_and_names_cameras"]
    env = {**os.environ, "PEARL_OSMESA_LIB": "no-such-osmesa-library", "MUJOCO_GL": "osmesa"}
    env.pop("PYOPENGL_PLATFORM", None)  # an earlier in-process robosuite import may have set it to egl
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", *render_tests],
                            cwd=repo_root, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "3 skipped" in result.stdout and "failed" not in result.stdout
    assert "SKIPPED [3]" in result.stdout and "libOSMesa is missing" in result.stdout  # one reason, all three
    assert "apt-get install libosmesa6" in result.stdout
