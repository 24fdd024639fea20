"""Off-screen rollout videos of one seed's deterministic policy, on any suite's task.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when the first renderer is created, so it is set
here, right before rendering, and nowhere else: ``osmesa`` (software, needs the system package
``libosmesa6``) on CPU, ``egl`` (``libegl1``) with CUDA. A value the user already exported wins.
The task's suite draws each frame (``Suite.video_frame``): Meta-World through gymnasium (camera
``video.camera``), Robomimic through :class:`pipeline.envs.robomimic.OffscreenRenderer` (camera
``video.robomimic_camera``).
"""

from __future__ import annotations

import importlib
import os
import threading
from pathlib import Path

import numpy as np

from pipeline.atomic import atomic_file
from pipeline.config import VideoConfig
from pipeline.evaluate import BatchPolicy, EnvPool


def select_backend(cfg: VideoConfig) -> str:
    if cfg.backend != "auto":
        return cfg.backend
    import torch

    return "egl" if torch.cuda.is_available() else "osmesa"


def preload_gl_backend(backend: str) -> None:
    """Import MuJoCo's module for ``backend`` (which loads PyOpenGL) on a thread of its own, before any
    renderer exists. PyOpenGL keeps the ImportError of its optional accelerator, and that error's
    traceback keeps every frame of the importing stack alive: imported while gymnasium built the
    first renderer, it held that renderer until interpreter shutdown, whose ``__del__`` then printed
    "'NoneType' object has no attribute 'OSMesaDestroyContext'". Best effort: a backend that fails
    to load here fails, with its own message, where the renderer is built."""

    def load() -> None:
        try:
            importlib.import_module(f"mujoco.{backend}")
        except Exception:  # noqa: BLE001 (reported where the renderer is built)
            pass

    worker = threading.Thread(target=load, name=f"load-{backend}")
    worker.start()
    worker.join()


def rollout_frames(policy: BatchPolicy, seed_index: int, num_seeds: int, task: str, env_seed: int, episode_length: int, cfg: VideoConfig) -> tuple[list[np.ndarray], list[bool]]:
    """Frames of ``cfg.episodes`` episodes (each ends 10 frames after its first success)."""
    os.environ.setdefault("MUJOCO_GL", select_backend(cfg))
    preload_gl_backend(os.environ["MUJOCO_GL"])
    pool = EnvPool(task, 1, episode_length)  # its start() reseeds either suite's env like the evaluation
    env, frames, successes = pool.envs[0], [], []
    try:
        for k in range(cfg.episodes):
            obs, done, succeeded, tail = pool.start(0, env_seed + k), False, False, 10 * cfg.frame_every
            t = 0
            while not done and tail > 0:
                batch = np.zeros((num_seeds, 1, obs.shape[0]), dtype=np.float32)
                batch[seed_index, 0] = obs
                step = env.step(policy(batch)[seed_index, 0])
                obs, done, t = step.obs, step.truncated, t + 1
                succeeded |= step.success
                tail -= succeeded
                if t % cfg.frame_every == 0:
                    frames.append(pool.suite.video_frame(env, cfg))
            successes.append(bool(succeeded))
    finally:
        pool.close()
    return frames, successes


def write_video(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    """GIF through Pillow; MP4 through imageio's ffmpeg plugin (``pip install imageio-ffmpeg``)."""
    import imageio.v3 as iio

    if not frames:
        raise ValueError(f"{path}: no frames to write")
    with atomic_file(path) as tmp:  # same suffix as path; the previous video stays whole if cut short
        if path.suffix == ".gif":
            iio.imwrite(tmp, np.stack(frames), duration=1000 / fps, loop=0)
        else:
            try:
                iio.imwrite(tmp, np.stack(frames), fps=fps, codec="libx264")
            except Exception as err:  # imageio raises several types when no ffmpeg backend exists
                raise RuntimeError(f"{path}: cannot write MP4 ({err}); install imageio-ffmpeg or set video.format: gif") from None
    return path


def record_video(policy: BatchPolicy, num_seeds: int, task: str, env_seed: int, episode_length: int, cfg: VideoConfig, path: Path) -> dict:
    """Render and write the rollouts; return what the report needs to link them."""
    if cfg.seed_index >= num_seeds:
        raise ValueError(f"video.seed_index={cfg.seed_index} but the run has only {num_seeds} seeds")
    frames, successes = rollout_frames(policy, cfg.seed_index, num_seeds, task, env_seed, episode_length, cfg)
    write_video(frames, path, cfg.fps)
    return {"path": str(path), "frames": len(frames), "seed_index": cfg.seed_index, "episode_success": successes}
