"""Meta-World v3 tasks with the goal hidden, seeded, and their scripted experts.

The paper sets ``_partially_observable=True`` so the policy never sees the goal. The scripted
experts of ``metaworld.policies`` do read the goal from the observation, so :class:`MetaWorldEnv`
hands them the goal-observable state while the recorded observation keeps the goal zeroed.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from functools import cache

import numpy as np

from pipeline.envs import UnknownTaskError as _UnknownTask, plain_scene

PAPER_SOURCE_TASKS = ("button-press", "faucet-close")
PAPER_TARGET_TASKS = ("window-open", "door-close", "drawer-open", "sweep-into")
PAPER_TASKS = PAPER_SOURCE_TASKS + PAPER_TARGET_TASKS
ENV_VERSION = "v3"
EPISODE_LENGTH = 500
OBS_DIM = 39
ACTION_DIM = 4
GOAL_SLICE = slice(36, 39)  # the last three dims hold the goal position

# the scripted experts warn on every call that their gains exceed the [-1, 1] action box
warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")


class UnknownTaskError(_UnknownTask):
    """A task name that Meta-World v3 does not have."""


@cache
def available_tasks() -> tuple[str, ...]:
    """Every Meta-World v3 task name, without the ``-v3`` suffix."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_HIDDEN

    return tuple(sorted(k.removesuffix("-v3-goal-hidden") for k in ALL_V3_ENVIRONMENTS_GOAL_HIDDEN))


def check_task(task: str) -> str:
    """Return ``task`` or raise :class:`UnknownTaskError` listing the valid names."""
    if task not in available_tasks():
        raise UnknownTaskError(
            f"unknown Meta-World task {task!r}; valid v3 tasks: {', '.join(available_tasks())}"
        )
    return task


@dataclass
class Step:
    obs: np.ndarray  # goal hidden, as recorded
    reward: float
    success: bool
    truncated: bool


class MetaWorldEnv:
    """One goal-hidden Meta-World v3 task whose object and goal positions are redrawn every reset
    from a seeded generator (Meta-World freezes them after construction by default)."""

    def __init__(self, task: str, seed: int, max_steps: int = EPISODE_LENGTH):
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_HIDDEN

        self.task = check_task(task)
        self.env = ALL_V3_ENVIRONMENTS_GOAL_HIDDEN[f"{task}-v3-goal-hidden"](seed=seed)
        self.env._freeze_rand_vec = False
        self.env.seeded_rand_vec = True
        self.env.seed(seed)
        self.max_steps = min(max_steps, self.env.max_path_length)
        self.obs_dim, self.action_dim = OBS_DIM, ACTION_DIM
        self._t = 0
        self._obs: np.ndarray | None = None
        self._render_key: tuple[str, int] | None = None
        self._camera_upside_down = False

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset()
        self._t, self._obs = 0, obs.astype(np.float32)
        return self._obs

    def reseed(self, seed: int) -> None:
        """Make the next reset equal a fresh env of ``seed`` (Meta-World reseeds its placement generator)."""
        self.env.seed(seed)

    def goal_observable_state(self) -> np.ndarray:
        """The current observation with the true goal filled in, for scripted experts only."""
        full = np.array(self._obs, dtype=np.float64)
        full[GOAL_SLICE] = self.env._get_pos_goal()
        return full

    def step(self, action: np.ndarray) -> Step:
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        obs, reward, _, truncated, info = self.env.step(action)
        self._t += 1
        self._obs = obs.astype(np.float32)
        return Step(self._obs, float(reward), bool(info["success"]), truncated or self._t >= self.max_steps)

    def render(self, camera: str, size: int = 240) -> np.ndarray:
        """An upright ``size`` x ``size`` RGB frame from the model camera ``camera``. Gymnasium's renderer
        fixes its camera and frame size when it is built (setting them later changes nothing: frames
        came out 480 x 480 from the free camera), so one is built per (camera, size)."""
        if self._render_key != (camera, size):
            self._build_renderer(camera, size)
        frame = self.env.mujoco_renderer.render("rgb_array")
        return np.ascontiguousarray(frame[::-1, ::-1]) if self._camera_upside_down else frame

    def _build_renderer(self, camera: str, size: int) -> None:
        import mujoco
        from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

        model, data = self.env.model, self.env.data
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam < 0:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
            raise ValueError(f"video.camera: {camera!r} is not a camera of {self.task}; its cameras: {names}")
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)  # the offscreen buffer bounds a frame
        model.vis.global_.offheight = max(model.vis.global_.offheight, size)
        self.env.mujoco_renderer.close()
        self.env.mujoco_renderer = MujocoRenderer(model, data, width=size, height=size, camera_id=cam)
        plain_scene(self.env.mujoco_renderer._get_viewer("rgb_array").scn)
        # Meta-World's corner cameras point their image's up axis at the floor (xyaxes in xyz_base.xml)
        self._camera_upside_down = bool(model.cam_mat0[cam].reshape(3, 3)[2, 1] < 0)
        self._render_key = (camera, size)

    def close(self) -> None:
        self.env.close()


def _policy_class_name(task: str) -> str:
    camel = "".join(part.capitalize() for part in re.split(r"[-_]", task))
    return f"Sawyer{camel}V3Policy"


class ScriptedExpert:
    """The ``metaworld.policies`` expert for a task, fed the goal-observable state."""

    def __init__(self, task: str):
        import metaworld.policies as policies

        name = _policy_class_name(check_task(task))
        if not hasattr(policies, name):
            raise UnknownTaskError(f"Meta-World has no scripted expert {name} for task {task!r}")
        self.policy = getattr(policies, name)()

    def act(self, env: MetaWorldEnv) -> np.ndarray:
        return np.clip(self.policy.get_action(env.goal_observable_state()), -1.0, 1.0).astype(np.float32)
