"""Rollout videos on a Robomimic task: robosuite's Lift rendered off-screen through MuJoCo (osmesa on CPU)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from pipeline.config import VideoConfig
from pipeline.envs.robomimic import RobomimicEnv
from pipeline.video import record_video, rollout_frames

TASK = "lift-mh"


def zero_policy(obs: np.ndarray) -> np.ndarray:
    return np.zeros((*obs.shape[:2], 7), dtype=np.float32)


def test_lift_video_frames_and_gif(tmp_path):
    cfg = VideoConfig(episodes=1, frame_every=5, size=64, fps=5)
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
