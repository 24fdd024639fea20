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

import json
import logging
from dataclasses import dataclass
from functools import cache

import numpy as np

# robosuite warns at import about optional packages and a missing private macro file
logging.getLogger("robosuite_logs").setLevel(logging.ERROR)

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
ROBOT_DIMS = 7 * 4 + 3 + 4 + 2 + 2  # joint pos/cos/sin/vel, eef pos/quat, gripper qpos/qvel
ACTION_DIM = 7
CONTROL_FREQ = 20
HORIZONS = {"lift": 400, "can": 400, "square": 800}  # defaults: room for Square's slow operators


class UnknownRobomimicTaskError(ValueError):
    """A name that is not ``<lift|can|square>-<mh|ph>``."""


def robomimic_tasks() -> tuple[str, ...]:
    """Every accepted task name, e.g. ``square-mh``."""
    return tuple(f"{t}-{d}" for t in TASKS for d in DATASET_TYPES)


def is_robomimic_task(task: str) -> bool:
    return task in robomimic_tasks()


def check_robomimic_task(task: str) -> str:
    if not is_robomimic_task(task):
        raise UnknownRobomimicTaskError(f"unknown Robomimic task {task!r}; valid: {', '.join(robomimic_tasks())}")
    return task


def base_task(task: str) -> str:
    """``can-mh`` -> ``can``."""
    return check_robomimic_task(task).split("-")[0]


def obs_dim(task: str) -> int:
    return OBJECT_DIMS[base_task(task)] + ROBOT_DIMS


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
    import robosuite  # noqa: F401  (its import configures the logger we silence)

    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)
    for handler in logging.getLogger("robosuite_logs").handlers:
        handler.setLevel(logging.ERROR)


class RobomimicEnv:
    """One seeded robosuite task with Robomimic's observation and action conventions.

    Same interface as :class:`pipeline.envs.metaworld.MetaWorldEnv` (``reset``, ``step``,
    ``obs_dim``, ``action_dim``, ``close``), plus ``sim`` access for the scripted demonstrators.
    """

    def __init__(self, task: str, seed: int, max_steps: int | None = None):
        _quiet_robosuite()
        import robosuite

        self.task = check_robomimic_task(task)
        self.base = base_task(task)
        self.max_steps = max_steps or HORIZONS[self.base]
        self.kwargs = env_kwargs(task, self.max_steps)
        self.env = robosuite.make(TASKS[self.base], seed=seed, **self.kwargs)
        self.obs_dim, self.action_dim = obs_dim(task), ACTION_DIM
        self._t = 0
        self.raw: dict = {}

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

    def close(self) -> None:
        self.env.close()


def robosuite_version() -> str:
    import robosuite

    return robosuite.__version__
