"""Generated Robomimic multi-human (MH) datasets: scripted operators at three proficiency levels.

Robomimic's MH data come from 6 operators, 2 per proficiency level (better, okay, worse), 50
demonstrations each. Robomimic's files cannot be downloaded here, so scripted waypoint
demonstrators stand in for the humans. They read the simulator's object poses and drive the OSC
pose controller through reach, grasp, lift, carry and place (Square: grasp across the handle,
align the nut's yaw and hole with the peg, lower it slowly while servoing the hole over the peg and
lift and re-align if it jams on the top; Can/Square: open and retreat, which robosuite's success
check requires). Fine motions (the grasps, Square's insertion, Can's lowering and release) are done
with care at every level: no detours, damped noise; the levels differ in the free motions and in
pauses. A level sets how well an operator moves: slower gains, more (temporally correlated) action
noise, hesitations (pauses), detours (a random waypoint offset) and fumbles (letting go, then
retrying). Two operators of a level differ in style (approach height, straight-line vs.
lift-then-move paths).

The demonstrations are written in Robomimic's hdf5 layout (see pipeline/collect/robomimic_hdf5.py)
and the target store is built from that file by the same importer that reads real files.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.envs.robomimic import RobomimicEnv, base_task, obs_dict

LEVELS = ("better", "okay", "worse")  # Robomimic's proficiency masks, best first
POS_SCALE = 0.05  # OSC: an action of 1 moves the end effector 5 cm per step
ROT_SCALE = 0.5  # and rotates it 0.5 rad per step
OPEN, CLOSED = -1.0, 1.0


@dataclass(frozen=True)
class OperatorStyle:
    """How one scripted operator moves (see :func:`operator_styles`)."""

    name: str
    level: str
    gain: float  # proportional gain of the position command (1 = reach the waypoint in one step)
    max_speed: float  # cap on the commanded position action, in [0, 1]
    noise_std: float  # std of the temporally correlated action noise
    hesitate_prob: float  # per-step probability of pausing
    hesitate_steps: tuple[int, int]  # pause length range
    detour_prob: float  # per-waypoint probability of a random offset waypoint first
    detour_size: float  # metres
    fumble_prob: float  # per-step probability of letting the object go while carrying it
    approach_height: float  # metres above the grasp point before descending
    lift_first: bool  # lift straight up, then move (True) or move diagonally (False)


def operator_styles(levels: tuple[str, ...] = LEVELS) -> list[OperatorStyle]:
    """Two operators per level, better -> worse: slower, noisier, more pauses, detours and fumbles."""
    table = {
        "better": dict(gain=0.9, max_speed=1.0, noise_std=0.03, hesitate_prob=0.0, hesitate_steps=(0, 0),
                       detour_prob=0.0, detour_size=0.0, fumble_prob=0.0),
        "okay": dict(gain=0.6, max_speed=0.7, noise_std=0.12, hesitate_prob=0.015, hesitate_steps=(5, 15),
                     detour_prob=0.25, detour_size=0.05, fumble_prob=0.0),
        "worse": dict(gain=0.45, max_speed=0.5, noise_std=0.25, hesitate_prob=0.03, hesitate_steps=(10, 30),
                      detour_prob=0.6, detour_size=0.08, fumble_prob=0.004),
    }
    styles = []
    for level in levels:
        for k, (height, lift_first, speed) in enumerate(((0.08, False, 1.0), (0.12, True, 0.85))):
            knobs = dict(table[level])
            knobs["max_speed"] *= speed
            styles.append(OperatorStyle(name=f"{level}_operator_{k + 1}", level=level, approach_height=height,
                                        lift_first=lift_first, **knobs))
    return styles


# ------------------------------------------------------------------ geometry of the simulator


def _yaw_of_quat_xyzw(q: np.ndarray) -> float:
    x, y, z, w = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def _down_rotation(yaw: float) -> np.ndarray:
    """Gripper pointing down whose x axis points along ``yaw`` (the fingers close along it)."""
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ np.diag([1.0, -1.0, -1.0])


def _axis_angle(rot: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix."""
    angle = np.arccos(np.clip((np.trace(rot) - 1) / 2, -1.0, 1.0))
    if angle < 1e-6:
        return np.zeros(3)
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    norm = np.linalg.norm(axis)
    if norm < 1e-6:  # angle near pi: take the axis from the symmetric part
        axis = np.sqrt(np.clip((np.diag(rot) + 1) / 2, 0, None))
        return axis * angle
    return axis / norm * angle


PEG_TOP = 0.95  # z of the square peg's top face (pegs_arena.xml: centre 0.85, half height 0.1)
HANDLE_GRASP_OUT = 0.008  # metres; the handle reaches 0.025 beyond its site


class Scene:
    """Read-only views of the simulator the demonstrators plan with."""

    def __init__(self, env: RobomimicEnv):
        self.env, self.base = env, env.base
        e = env.env
        self.eef_site = e.robots[0].eef_site_id["right"]
        if self.base == "square":
            nut = e.nuts[0]
            self.nut_body = e.obj_body_id[nut.name]
            self.handle_site = e.sim.model.site_name2id(nut.important_sites["handle"])
            self.peg_body = e.peg1_body_id

    @property
    def sim(self):
        return self.env.env.sim

    def eef_pos(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.eef_site])

    def eef_rot(self) -> np.ndarray:
        return np.array(self.sim.data.site_xmat[self.eef_site]).reshape(3, 3)

    def object_pos(self) -> np.ndarray:
        raw = self.env.raw
        key = {"lift": "cube_pos", "can": "Can_pos", "square": "SquareNut_pos"}[self.base]
        return np.array(raw[key])

    def object_yaw(self) -> float:
        raw = self.env.raw
        key = {"lift": "cube_quat", "can": "Can_quat", "square": "SquareNut_quat"}[self.base]
        return _yaw_of_quat_xyzw(np.asarray(raw[key]))

    def handle_pos(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.handle_site])

    def grasp_pos(self) -> np.ndarray:
        """Where the fingers take the nut: on the handle, ``HANDLE_GRASP_OUT`` beyond its site (away
        from the ring), so that no finger lands on the ring's corner or, at the peg, on the peg."""
        out = self.handle_pos() - self.object_pos()
        out[2] = 0.0
        return self.handle_pos() + HANDLE_GRASP_OUT * out / max(np.linalg.norm(out), 1e-9)

    def peg_pos(self) -> np.ndarray:
        return np.array(self.sim.data.body_xpos[self.peg_body])

    def gripper_yaw(self) -> float:
        """Continuous yaw of the gripper's x axis, in (HOME_YAW - pi, HOME_YAW + pi]."""
        rot = self.eef_rot()
        return HOME_YAW + _wrap(float(np.arctan2(rot[1, 0], rot[0, 0])) - HOME_YAW)

    def gripper_width(self) -> float:
        q = self.env.raw["robot0_gripper_qpos"]
        return float(q[0] - q[1])


# ------------------------------------------------------------------ waypoint plans


@dataclass
class Waypoint:
    """Go to ``pos`` (a callable of the scene, re-evaluated every step: closed loop) with the gripper
    command ``grip``; done when within ``tol`` metres (and ``yaw_tol`` rad), or when ``until`` (a
    predicate of the scene) holds if given, or after ``max_steps`` (then go back to the waypoint
    named ``fallback`` if given: a retry); then hold ``settle`` more steps. ``precise`` marks fine
    motions: no detours and damped noise (operators of every level take care there)."""

    name: str
    pos: object
    grip: float
    yaw: object = None
    tol: float = 0.01
    yaw_tol: float = 0.08
    settle: int = 0
    max_steps: int = 150
    speed: float = 1.0  # multiplies the operator's speed cap
    until: object = None
    fallback: str | None = None
    precise: bool = False
    detour_tol: float | None = None  # a detour point counts as reached within this (default ``tol``)


PRECISE_NOISE = 0.35  # noise factor of precise waypoints


def _plan(scene: Scene, style: OperatorStyle, rng: np.random.Generator) -> list[Waypoint]:
    return {"lift": _plan_lift, "can": _plan_can, "square": _plan_square}[scene.base](scene, style, rng)


def _above(point, height):
    return lambda s: point(s) + np.array([0.0, 0.0, height])


def _plan_lift(scene: Scene, style: OperatorStyle, rng: np.random.Generator) -> list[Waypoint]:
    cube = Scene.object_pos
    yaw0 = scene.object_yaw()
    yaw = HOME_YAW + _quarter_wrap(yaw0 - HOME_YAW)  # the cube is square: the nearest face pair
    lift_z = scene.object_pos()[2] + 0.15
    return [
        Waypoint("reach", _above(cube, style.approach_height), OPEN, yaw=lambda s: yaw, tol=0.015),
        Waypoint("descend", _above(cube, -0.005), OPEN, yaw=lambda s: yaw, tol=0.008),
        Waypoint("grasp", _above(cube, -0.005), CLOSED, yaw=lambda s: yaw, tol=1.0, settle=8),
        Waypoint("lift", lambda s: np.array([*s.eef_pos()[:2], lift_z]), CLOSED, tol=0.02, settle=5),
    ]


# the Panda cannot reach the can's nominal drop point (0.1975, 0.4025); aim at the near corner of its
# bin quadrant (x > 0.1, y > 0.28), far enough from the dividers there that the can (radius ~3.3 cm)
# does not land on one of them (at (0.13, 0.32) it sometimes stood on them, above the success height)
CAN_DROP = np.array([0.16, 0.35])


def _plan_can(scene: Scene, style: OperatorStyle, rng: np.random.Generator) -> list[Waypoint]:
    can = Scene.object_pos
    carry_z = 1.05
    drop = CAN_DROP + rng.uniform(-0.015, 0.015, 2)
    lift_xy = []  # lift straight up from where the grasp was (noise and pauses must not walk it away)

    def lift(s):
        if not lift_xy:
            lift_xy.append(s.eef_pos()[:2])
        return np.array([*lift_xy[0], carry_z])

    def around_can(s):  # centred, fingers low enough; the fingers touch the table before the centre
        offset = s.eef_pos() - s.object_pos()
        return np.linalg.norm(offset[:2]) < 0.012 and offset[2] < 0.015

    plan = [
        Waypoint("reach", _above(can, style.approach_height), OPEN, yaw=lambda s: HOME_YAW, tol=0.02,
                 detour_tol=0.04),
        Waypoint("descend", _above(can, 0.0), OPEN, yaw=lambda s: HOME_YAW, until=around_can, max_steps=60,
                 precise=True),
        Waypoint("grasp", _above(can, 0.0), CLOSED, yaw=lambda s: HOME_YAW, tol=1.0, settle=8, precise=True),
        Waypoint("lift", lift, CLOSED, tol=0.03, detour_tol=0.04),
    ]
    if not style.lift_first:
        plan.pop()  # this operator lifts and carries in one diagonal move
    plan += [
        Waypoint("carry", lambda s: np.array([*drop, carry_z]), CLOSED, yaw=lambda s: HOME_YAW, tol=0.03,
                 detour_tol=0.04),
        Waypoint("lower", lambda s: np.array([*drop, 0.93]), CLOSED, tol=0.015, precise=True),
        Waypoint("release", lambda s: np.array([*drop, 0.93]), OPEN, tol=1.0, settle=6, precise=True),
        Waypoint("retreat", lambda s: np.array([*s.eef_pos()[:2], 1.08]), OPEN, tol=0.02),
    ]
    return plan


# the gripper's yaw (its x axis) is pi/2 at the Panda's home pose; joint 7's limits allow roughly
# [-0.5, 5.1] rad of it, so yaws are kept continuous around the home yaw, never wrapped
HOME_YAW = np.pi / 2
YAW_RANGE = (-0.4, 4.6)


def _square_yaws(nut_yaw: float) -> tuple[float, float]:
    """Gripper yaw at the grasp and at the peg (continuous, inside ``YAW_RANGE``).

    The fingers (which close along the gripper's x axis) close across the handle from either side
    (gripper yaw = nut yaw + pi/2 + k pi): closing along it would put one finger inside the nut's
    hole, where it lands on the peg's top and jams the nut there. At the peg
    the handle must point back towards the robot or sideways (the Panda cannot hold the nut with
    the handle pointing away), i.e. nut yaw pi, pi/2 or -pi/2 (the peg is square). Choose the
    combination closest to the home yaw with the smallest turn.
    """
    best = None
    for k in range(-2, 4):
        grasp = nut_yaw + np.pi / 2 + k * np.pi
        if not YAW_RANGE[0] <= grasp <= YAW_RANGE[1]:
            continue
        for final_nut in (np.pi, np.pi / 2, -np.pi / 2):
            for m in range(-2, 3):
                turn = final_nut - nut_yaw + 2 * np.pi * m
                place = grasp + turn
                if not YAW_RANGE[0] <= place <= YAW_RANGE[1]:
                    continue
                cost = abs(grasp - HOME_YAW) + abs(place - HOME_YAW) + 0.5 * abs(turn)
                if best is None or cost < best[0]:
                    best = (cost, grasp, place)
    return best[1], best[2]


def _quarter_wrap(angle: float) -> float:
    return float((angle + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def _plan_square(scene: Scene, style: OperatorStyle, rng: np.random.Generator) -> list[Waypoint]:
    handle = Scene.grasp_pos
    nut_yaw0 = scene.object_yaw()
    grasp_yaw, place_yaw = _square_yaws(nut_yaw0)
    nut_goal = nut_yaw0 + place_yaw - grasp_yaw
    carry_z = 1.02

    def fit_yaw(s):  # close the loop on the nut itself: it may have turned inside the fingers
        return s.gripper_yaw() + _quarter_wrap(nut_goal - s.object_yaw())

    def over_peg(z):  # move the gripper so the nut's centre (not the gripper) lands on the peg
        def target(s):
            offset = s.peg_pos()[:2] - s.object_pos()[:2]
            return np.array([*(s.eef_pos()[:2] + offset), z])
        return target

    def lowered(nut_z):  # the gripper's height that puts the nut's centre at ``nut_z``
        return lambda s: np.array([*over_peg(0.0)(s)[:2], s.eef_pos()[2] - (s.object_pos()[2] - nut_z)])

    def nut_inserted(s):  # the nut's ring is around the peg, below its top
        return s.object_pos()[2] < PEG_TOP - 0.015

    lift_xy = []  # lift straight up from where the grasp was (noise must not walk it away)

    def lift(s):
        if not lift_xy:
            lift_xy.append(s.eef_pos()[:2])
        return np.array([*lift_xy[0], carry_z])

    return [
        Waypoint("reach", _above(handle, style.approach_height), OPEN, yaw=lambda s: grasp_yaw, tol=0.012),
        Waypoint("descend", _above(handle, 0.0), OPEN, yaw=lambda s: grasp_yaw, tol=0.008, max_steps=60,
                 precise=True),
        Waypoint("grasp", _above(handle, 0.0), CLOSED, yaw=lambda s: grasp_yaw, tol=1.0, settle=8, precise=True),
        Waypoint("lift", lift, CLOSED, yaw=lambda s: grasp_yaw, tol=0.03),
        Waypoint("carry", over_peg(carry_z), CLOSED, yaw=lambda s: place_yaw, tol=0.006, yaw_tol=0.04),
        Waypoint("align", over_peg(0.99), CLOSED, yaw=fit_yaw, tol=0.003, yaw_tol=0.03, max_steps=80, precise=True),
        # slowly onto the peg, servoing the nut's hole over it; jammed on the top: lift and re-align
        Waypoint("insert", lowered(0.83), CLOSED, yaw=fit_yaw, until=nut_inserted, max_steps=50, speed=0.35,
                 fallback="align", precise=True),
        Waypoint("lower", lowered(0.83), CLOSED, yaw=fit_yaw, tol=0.01, max_steps=60, precise=True),
        Waypoint("release", lambda s: s.eef_pos(), OPEN, tol=1.0, settle=12, precise=True),
        # straight up and slowly: fast fingers drag the handle and tip the nut off the peg
        Waypoint("retreat", lambda s: np.array([*s.eef_pos()[:2], 1.0]), OPEN, tol=0.02, speed=0.3),
    ]


# ------------------------------------------------------------------ the operator


@dataclass
class ScriptedOperator:
    """Runs the waypoint plan of its task in the style of one operator; restarts the plan if the
    object was lost (a fumble or a failed grasp), as a human would retry."""

    style: OperatorStyle
    rng: np.random.Generator
    scene: Scene | None = None
    plan: list[Waypoint] = field(default_factory=list)
    index: int = 0
    steps_here: int = 0
    settle_left: int = -1
    pause_left: int = 0
    detour: np.ndarray | None = None
    noise: np.ndarray = field(default_factory=lambda: np.zeros(7))
    grip: float = OPEN

    def begin(self, env: RobomimicEnv) -> None:
        self.scene = Scene(env)
        self._restart()

    def _restart(self) -> None:
        self.plan = _plan(self.scene, self.style, self.rng)
        self.index, self.steps_here, self.settle_left, self.detour = 0, 0, -1, None
        self._maybe_detour()

    def _maybe_detour(self) -> None:
        if self.index < len(self.plan) and self.plan[self.index].precise:
            self.detour = None
            return
        if self.style.detour_prob and self.rng.random() < self.style.detour_prob:
            self.detour = self.rng.uniform(-1, 1, 3) * self.style.detour_size * np.array([1.0, 1.0, 0.5])
            self.detour[2] = abs(self.detour[2])  # never push down into the table

    def act(self) -> np.ndarray:
        s = self.style
        if self.pause_left > 0:
            self.pause_left -= 1
            return self._noisy(np.array([0, 0, 0, 0, 0, 0, self.grip]), scale=0.3)
        if s.hesitate_prob and self.rng.random() < s.hesitate_prob:
            self.pause_left = int(self.rng.integers(*s.hesitate_steps)) if s.hesitate_steps[1] else 0
        if self.index >= len(self.plan):  # plan done: hold still, or start over if it did not work
            if not self.scene.env.env._check_success():
                self._restart()
            return np.array([0, 0, 0, 0, 0, 0, self.grip])
        self._check_lost()
        wp = self.plan[self.index]
        target = np.asarray(wp.pos(self.scene), dtype=np.float64)
        if self.detour is not None:
            target = target + self.detour
        action = np.zeros(7)
        err = target - self.scene.eef_pos()
        command = s.gain * err / POS_SCALE
        norm = np.linalg.norm(command)
        if 1e-9 < norm < 0.15:  # OSC barely moves below this: keep a floor on the speed
            command *= 0.15 / norm
        action[:3] = np.clip(command, -s.max_speed * wp.speed, s.max_speed * wp.speed)
        # tilt back to pointing down; turn the yaw along the continuous difference (no wrap-around
        # through joint 7's limit)
        current_yaw = self.scene.gripper_yaw()
        rot_err = _axis_angle(_down_rotation(current_yaw) @ self.scene.eef_rot().T)
        yaw_diff = (wp.yaw(self.scene) - current_yaw) if wp.yaw is not None else 0.0
        rot_err[2] += yaw_diff
        yaw_err = abs(yaw_diff)
        action[3:6] = np.clip(0.8 * rot_err / ROT_SCALE, -0.6, 0.6)
        if s.fumble_prob and self.grip == CLOSED and wp.name in ("carry", "lift") and self.rng.random() < s.fumble_prob:
            self.grip = OPEN  # lets go; _check_lost restarts the plan
        elif wp.name not in ("carry", "lift") or self.grip == CLOSED:
            self.grip = wp.grip
        action[6] = self.grip
        self._advance(wp, np.linalg.norm(err), yaw_err)
        return self._noisy(action)

    def _noisy(self, action: np.ndarray, scale: float = 1.0) -> np.ndarray:
        # Ornstein-Uhlenbeck noise: humans drift, they do not jitter independently every step
        self.noise = 0.8 * self.noise + self.rng.normal(0.0, self.style.noise_std * 0.6, 7)
        noisy = action.copy()
        if self.index < len(self.plan) and self.plan[self.index].precise:
            scale *= PRECISE_NOISE
        noisy[:6] += scale * self.noise[:6] * np.array([1, 1, 1, 0.3, 0.3, 0.3])
        return np.clip(noisy, -1.0, 1.0).astype(np.float32)

    def _advance(self, wp: Waypoint, dist: float, yaw_err: float) -> None:
        self.steps_here += 1
        if self.settle_left > 0:
            self.settle_left -= 1
            if self.settle_left == 0:
                self._next()
            return
        if wp.until is not None:
            reached = bool(wp.until(self.scene))
        elif self.detour is not None and wp.detour_tol is not None:  # passing near a detour point is enough
            reached = dist < wp.detour_tol
        else:
            reached = dist < wp.tol and (wp.yaw is None or yaw_err < wp.yaw_tol)
        if reached and self.detour is not None:  # detour point reached: now the real waypoint
            self.detour = None
            return
        if not reached and self.steps_here >= wp.max_steps and wp.fallback is not None:
            self._next(to=[w.name for w in self.plan].index(wp.fallback))
        elif reached or self.steps_here >= wp.max_steps:
            if wp.settle:
                self.settle_left = wp.settle
            else:
                self._next()

    def _next(self, to: int | None = None) -> None:
        self.index = self.index + 1 if to is None else to
        self.steps_here, self.settle_left = 0, -1
        self._maybe_detour()

    def _check_lost(self) -> None:
        """Carrying but the object is not between the fingers any more: start over."""
        if self.index >= len(self.plan) or self.plan[self.index].name not in ("lift", "carry", "align", "insert"):
            return
        grip_point = self.scene.handle_pos() if self.scene.base == "square" else self.scene.object_pos()
        if np.linalg.norm(grip_point - self.scene.eef_pos()) > 0.05:
            self.grip = OPEN
            self._restart()


# ------------------------------------------------------------------ demonstrations


@dataclass
class Demo:
    """One demonstration in Robomimic's terms (obs of the step the action was taken in)."""

    obs: dict[str, np.ndarray]  # key -> (T+1, dim): T observations and the final next_obs
    actions: np.ndarray  # (T, 7)
    rewards: np.ndarray  # (T,) sparse: success flag
    dense: np.ndarray  # (T,) robosuite's shaped reward after each step
    states: np.ndarray  # (T, state_dim) simulator state each action was taken in
    success: np.ndarray  # (T,)
    operator: str
    level: str

    def __len__(self) -> int:
        return len(self.actions)


def record_demo(env: RobomimicEnv, operator: ScriptedOperator, max_steps: int, linger: int) -> Demo:
    """Roll out one demonstration; it stops ``linger`` steps after the first success (as Robomimic's
    operators end an episode once the task is done) or at ``max_steps``."""
    env.reset()
    operator.begin(env)
    obs, actions, rewards, dense, states, success = [obs_dict(env.raw, env.task)], [], [], [], [], []
    left = None
    for _ in range(max_steps):
        states.append(env.sim_state())
        action = operator.act()
        step = env.step(action)
        obs.append(obs_dict(env.raw, env.task))
        actions.append(np.clip(action, -1, 1))
        rewards.append(step.reward)
        dense.append(step.dense_reward)
        success.append(step.success)
        if step.success and left is None:
            left = linger
        if left is not None:
            left -= 1
            if left < 0:
                break
    return Demo(
        obs={k: np.stack([o[k] for o in obs]) for k in obs[0]},
        actions=np.asarray(actions, dtype=np.float64),
        rewards=np.asarray(rewards, dtype=np.float64),
        dense=np.asarray(dense, dtype=np.float64),
        states=np.asarray(states),
        success=np.asarray(success, dtype=bool),
        operator=operator.style.name,
        level=operator.style.level,
    )


def generate_demos(task: str, demos_per_operator: int, horizon: int, seed: int, linger: int,
                   levels: tuple[str, ...]) -> tuple[list[Demo], str]:
    """``demos_per_operator`` demonstrations of every operator of ``levels`` (2 per level), and the
    env_args JSON. One env seeded by ``seed``; each operator draws from its own seeded generator."""
    env = RobomimicEnv(task, seed=seed, max_steps=horizon)
    demos = []
    styles = operator_styles(levels)
    bar = tqdm(total=len(styles) * demos_per_operator, desc=f"{task} scripted MH", unit="demo")
    for k, style in enumerate(styles):
        operator = ScriptedOperator(style, np.random.default_rng([seed, k]))
        for _ in range(demos_per_operator):
            demos.append(record_demo(env, operator, horizon, linger))
            bar.update()
    bar.close()
    args = env.env_args()
    env.close()
    return demos, args


def level_summary(demos: list[Demo]) -> list[dict]:
    """Success rate, mean length and throughput per operator and per level (store attributes)."""
    rows = []
    for group in [*LEVELS, *sorted({d.operator for d in demos})]:
        mine = [d for d in demos if group in (d.level, d.operator)]
        if mine:
            rows.append({"group": group, "demos": len(mine),
                         "success_rate": float(np.mean([d.success.any() for d in mine])),
                         "mean_length": float(np.mean([len(d) for d in mine]))})
    return rows


def collect_scripted_mh(task: str, cfg, hdf5_path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Collector ``scripted_mh``: generate the demos of ``cfg.robomimic`` (a Config), write them to
    ``hdf5_path`` in Robomimic's layout and convert that file into the target store's arrays."""
    from pipeline.collect.robomimic_hdf5 import hdf5_target, write_robomimic_hdf5

    rm = cfg.robomimic
    horizon = rm.horizons[base_task(task)]
    start = time.perf_counter()
    demos, env_args = generate_demos(task, rm.demos_per_operator, horizon, cfg.seed, rm.linger, rm.levels)
    seconds = time.perf_counter() - start
    write_robomimic_hdf5(hdf5_path, demos, env_args, task)
    arrays, attrs = hdf5_target(task, hdf5_path, cfg, collector="scripted_mh")
    steps = int(sum(len(d) for d in demos))
    # throughput goes to the log, not the store: attributes must not depend on the machine or clock
    tqdm.write(f"{task}: generated {len(demos)} demos, {steps} env steps in {seconds:.0f} s "
               f"({steps / max(seconds, 1e-9):.0f} steps/s)")
    attrs.update(generation={"env_steps": steps}, operators=[asdict(s) for s in operator_styles(rm.levels)])
    return arrays, attrs
