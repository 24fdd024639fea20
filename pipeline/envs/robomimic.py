"""robosuite 1.5 tasks of Robomimic (Lift, PickPlaceCan, NutAssemblySquare) as Robomimic sees them.

Panda arm, OSC pose controller (delta end-effector pose, 7-dim actions in [-1, 1]: 3 position,
3 axis-angle rotation, 1 gripper) at 20 Hz, no cameras. The observation is Robomimic's low-dim
vector: the keys of :data:`OBS_KEYS` concatenated in that order (49 dims for Lift, 53 for Can and
Square). robosuite calls the first key ``object-state``, Robomimic's files call it ``object``.

Rewards: robosuite's sparse reward is the success flag; the shaped (dense) reward tracks the task
stage (reach, grasp, lift, hover) in [0, 1] and is kept for the scripted teacher (see
pipeline/collect/robomimic_mh.py), never as the task's reward.
"""

from __future__ import annotations

import importlib
import json
import logging
import os
from dataclasses import dataclass
from functools import cache

import numpy as np

from pipeline.envs import UnknownTaskError, plain_scene

# robosuite logs five warnings at import (optional packages, no private macro file), and its import
# resets the level of its logger, so a filter (which it leaves alone) drops everything below ERROR
logging.getLogger("robosuite_logs").addFilter(lambda record: record.levelno >= logging.ERROR)

TASKS = {"lift": "Lift", "can": "PickPlaceCan", "square": "NutAssemblySquare"}
DATASET_TYPES = ("mh", "ph")  # Robomimic's multi-human and proficient-human datasets
OBS_KEYS = (
    "object",
    "robot0_joint_pos",
    "robot0_joint_pos_cos",
    "robot0_joint_pos_sin",
    "robot0_joint_vel",
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "robot0_gripper_qvel",
)
OBJECT_DIMS = {"lift": 10, "can": 14, "square": 14}
ROBOT_KEY_DIMS = {  # the robot's keys of OBS_KEYS and their widths (Panda: 7 joints, 2 fingers)
    "robot0_joint_pos": 7, "robot0_joint_pos_cos": 7, "robot0_joint_pos_sin": 7, "robot0_joint_vel": 7,
    "robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "robot0_gripper_qvel": 2,
}
ROBOT_DIMS = sum(ROBOT_KEY_DIMS.values())
ACTION_DIM = 7
CONTROL_FREQ = 20


class UnknownRobomimicTaskError(UnknownTaskError):
    """A name that is not ``<lift|can|square>-<mh|ph>``."""


def robomimic_tasks() -> tuple[str, ...]:
    """Every accepted task name, e.g. ``square-mh``."""
    return tuple(f"{t}-{d}" for t in TASKS for d in DATASET_TYPES)


def check_robomimic_task(task: str) -> str:
    if task not in robomimic_tasks():
        raise UnknownRobomimicTaskError(f"unknown Robomimic task {task!r}; valid: {', '.join(robomimic_tasks())}")
    return task


def base_task(task: str) -> str:
    """``can-mh`` -> ``can``."""
    return check_robomimic_task(task).split("-")[0]


def obs_dim(task: str) -> int:
    return OBJECT_DIMS[base_task(task)] + ROBOT_DIMS


def key_slice(task: str, key: str) -> slice:
    """Where ``key`` of :data:`OBS_KEYS` sits in the task's flat observation (:func:`flatten_obs`)."""
    widths = {"object": OBJECT_DIMS[base_task(task)], **ROBOT_KEY_DIMS}
    start = sum(widths[k] for k in OBS_KEYS[: OBS_KEYS.index(key)])
    return slice(start, start + widths[key])


def env_kwargs(task: str, horizon: int) -> dict:
    """robosuite.make keyword arguments (also recorded as ``env_args`` in the hdf5 files)."""
    from robosuite.controllers import load_composite_controller_config

    return {
        "robots": ["Panda"],
        "controller_configs": load_composite_controller_config(controller="BASIC", robot="Panda"),
        "has_renderer": False,
        "has_offscreen_renderer": False,
        "use_camera_obs": False,
        "use_object_obs": True,
        "reward_shaping": True,  # dense reward for the teacher; the task reward is the success flag
        "control_freq": CONTROL_FREQ,
        "horizon": horizon,
        "ignore_done": True,
    }


# Robomimic's ``object`` layout (robosuite 1.2); robosuite 1.5's ``object-state`` puts the relative
# pose first for Can and Square, so the object vector is rebuilt from the individual observables
OBJECT_KEYS = {
    "lift": ("cube_pos", "cube_quat", "gripper_to_cube_pos"),
    "can": ("Can_pos", "Can_quat", "Can_to_robot0_eef_pos", "Can_to_robot0_eef_quat"),
    "square": ("SquareNut_pos", "SquareNut_quat", "SquareNut_to_robot0_eef_pos", "SquareNut_to_robot0_eef_quat"),
}


def object_obs(raw: dict, task: str) -> np.ndarray:
    return np.concatenate([np.asarray(raw[k], dtype=np.float64).ravel() for k in OBJECT_KEYS[base_task(task)]])


def obs_dict(raw: dict, task: str) -> dict[str, np.ndarray]:
    """Robomimic's low-dim observation keys (``OBS_KEYS``) from a robosuite observation dict."""
    return {key: (object_obs(raw, task) if key == "object" else np.asarray(raw[key], dtype=np.float64).ravel())
            for key in OBS_KEYS}


def flatten_obs(raw: dict, task: str) -> np.ndarray:
    """Robomimic's low-dim vector from a robosuite observation dict."""
    parts = obs_dict(raw, task).values()
    vec = np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts]).astype(np.float32)
    if len(vec) != obs_dim(task):
        raise RuntimeError(f"{task}: observation has {len(vec)} dims, Robomimic's low-dim layout has {obs_dim(task)}")
    return vec


@dataclass
class Step:
    obs: np.ndarray
    reward: float  # sparse: 1.0 on success
    success: bool
    truncated: bool
    dense_reward: float  # robosuite's shaped stage reward in [0, 1]


@cache
def _quiet_robosuite() -> None:
    # robosuite's import forces MUJOCO_GL=egl (its macro MUJOCO_GPU_RENDERING) unless osmesa/glx is
    # set; it does not render for us, so undo that and leave the choice to the user / pipeline.video
    user_gl = os.environ.get("MUJOCO_GL")
    import robosuite  # noqa: F401  (its import configures the logger we silence)

    if user_gl is None:
        os.environ.pop("MUJOCO_GL", None)
    else:
        os.environ["MUJOCO_GL"] = user_gl
    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
    for handler in logging.getLogger("robosuite_logs").handlers:
        handler.setLevel(logging.ERROR)


class RobomimicEnv:
    """One seeded robosuite task with Robomimic's observation and action conventions.

    Same interface as :class:`pipeline.envs.metaworld.MetaWorldEnv` (``reset``, ``step``,
    ``obs_dim``, ``action_dim``, ``close``), plus ``sim`` access for the scripted demonstrators.
    """

    def __init__(self, task: str, seed: int, max_steps: int):
        """``max_steps``: the episode horizon (params ``robomimic.horizons`` or ``eval.episode_length``)."""
        _quiet_robosuite()
        import robosuite

        self.task = check_robomimic_task(task)
        self.base = base_task(task)
        self.max_steps = max_steps
        self.kwargs = env_kwargs(task, self.max_steps)
        self.env = robosuite.make(TASKS[self.base], seed=seed, **self.kwargs)
        self.obs_dim, self.action_dim = obs_dim(task), ACTION_DIM
        self._t = 0
        self.raw: dict = {}
        self._renderer: OffscreenRenderer | None = None  # made by the first render()

    def reseed(self, seed: int) -> None:
        """Make the next reset equal a fresh env of ``seed``. robosuite draws every placement and
        robot-init sample from the one generator ``env.rng`` (the samplers hold a reference to it),
        so its state is replaced in place."""
        self.env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state

    def reset(self) -> np.ndarray:
        self.env.reset()
        # the relative object features read a cache the first pass has not filled yet: refresh
        self.raw = self.env._get_observations(force_update=True)
        self._t = 0
        return flatten_obs(self.raw, self.task)

    def step(self, action: np.ndarray) -> Step:
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.raw, dense, _, _ = self.env.step(action)
        self._t += 1
        success = bool(self.env._check_success())
        return Step(
            obs=flatten_obs(self.raw, self.task),
            reward=float(success),
            success=success,
            truncated=self._t >= self.max_steps,
            dense_reward=float(dense),
        )

    @property
    def sim(self):
        return self.env.sim

    def sim_state(self) -> np.ndarray:
        """Flattened MuJoCo state (time, qpos, qvel), Robomimic's ``states`` rows."""
        return np.asarray(self.env.sim.get_state().flatten(), dtype=np.float64)

    def env_args(self) -> str:
        """Robomimic's ``data`` attribute ``env_args`` (JSON): env name, type 1 = robosuite, kwargs."""
        return json.dumps({"env_name": TASKS[self.base], "type": 1, "env_version": robosuite_version(),
                           "env_kwargs": self.kwargs})

    def render(self, camera: str, size: int) -> np.ndarray:
        """Upright RGB frame ``(size, size, 3)`` uint8 from one of the task's cameras. The renderer
        is made on the first call, so runs without video pay nothing."""
        if self._renderer is None:
            self._renderer = OffscreenRenderer()
        return self._renderer.render(self.env.sim.model._model, self.env.sim.data._data, camera, size)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self.env.close()


class OffscreenRenderer:
    """MuJoCo off-screen rendering of a robosuite sim, without robosuite's renderer (that one picks
    its GL backend once, at import). The backend is ``MUJOCO_GL`` at the first render: ``osmesa``
    (CPU) or ``egl`` (GPU), else see :func:`gl_context_class`. robosuite builds a new model at
    every reset (hard reset), so the scene and render context follow the model object."""

    def __init__(self):
        self._gl = None
        self._gl_size = 0
        self._model = None
        self._scene = self._context = None

    def _prepare(self, model, size: int) -> None:
        import mujoco

        if self._context is not None:  # freed in the GL context that made it
            self._gl.make_current()
            self._context.free()
        if self._gl is None or size > self._gl_size:
            if self._gl is not None:
                self._gl.free()
            self._gl, self._gl_size = gl_context_class()(size, size), size
        self._gl.make_current()
        # the offscreen framebuffer defaults to 640 x 480: make room for the frame
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
        model.vis.global_.offheight = max(model.vis.global_.offheight, size)
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        plain_scene(self._scene)
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._model = model

    def render(self, model, data, camera: str, size: int) -> np.ndarray:
        import mujoco

        if model is not self._model or size > self._gl_size:
            self._prepare(model, size)
        self._gl.make_current()
        cam = mujoco.MjvCamera()
        cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam.fixedcamid < 0:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
            raise ValueError(f"no camera {camera!r} in this robosuite task; cameras: {', '.join(names)}")
        option = mujoco.MjvOption()
        option.geomgroup[0] = 0  # collision meshes, hidden as robosuite's renderer does (group 1 = visual)
        mujoco.mjv_updateScene(model, data, option, None, cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        rect = mujoco.MjrRect(0, 0, size, size)
        mujoco.mjr_render(rect, self._scene, self._context)
        frame = np.empty((size, size, 3), dtype=np.uint8)
        mujoco.mjr_readPixels(frame, None, rect, self._context)
        return np.flipud(frame).copy()  # OpenGL rows start at the bottom

    def close(self) -> None:
        if self._context is not None:
            self._gl.make_current()
            self._context.free()
        if self._gl is not None:
            self._gl.free()
        self._gl = self._model = self._scene = self._context = None


def gl_context_class():
    """MuJoCo's GL context class for ``MUJOCO_GL`` as it is now (``mujoco.gl_context`` froze its
    choice when mujoco was first imported, often before anyone set the variable). Unset on a
    machine without a display: osmesa, which always works."""
    backend = os.environ.get("MUJOCO_GL", "").lower().strip() or ("" if os.environ.get("DISPLAY") else "osmesa")
    if backend in ("osmesa", "egl"):
        return importlib.import_module(f"mujoco.{backend}").GLContext
    from mujoco import gl_context

    if gl_context.GLContext is None:
        raise RuntimeError(f"MUJOCO_GL={backend!r} disables rendering; set it to osmesa (CPU) or egl (GPU)")
    return gl_context.GLContext


def robosuite_version() -> str:
    import robosuite

    return robosuite.__version__
