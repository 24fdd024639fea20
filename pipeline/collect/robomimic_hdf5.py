"""Robomimic's hdf5 layout: write generated demonstrations, read real ``low_dim.hdf5`` files, and
convert either into the ``target`` store (collector ``robomimic_hdf5``, also the last step of
``scripted_mh``).

Layout (Robomimic v0.1+)::

    data/                      attrs: total (transitions), env_args (JSON)
      demo_<i>/                attrs: num_samples
        obs/<key>, next_obs/<key>   (T, dim) per low-dim key
        actions (T, 7), rewards (T,), dones (T,), states (T, state_dim)
    mask/<filter key>          demo names, e.g. better, okay, worse, better_operator_1, train

The target store's ``rewards`` are the scripted teacher's (``robomimic.oracle``), because every
label method and the PT oracle sum them over segments:

* ``proficiency`` (default): ``level value + dense progress``, level values better 3, okay 2,
  worse 1 (random 0); over an H-step segment that is ``H * level + (dense_end - dense_start)``,
  and dense progress lies in [-1, 1], so a higher proficiency level always wins and within a level
  the segment that advances the task more wins.
* ``dense_progress``: ``dense_t - dense_{t-1}`` only (ignores who demonstrated).
* ``sparse``: robosuite's success reward (almost all segment pairs tie).

Dense rewards are rebuilt from the recorded simulator states (robosuite's shaped reward), the
same way for generated and real files; the sparse task reward is kept as ``env_rewards``.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.artifacts import ArtifactError
from pipeline.atomic import atomic_file
from pipeline.envs.robomimic import ACTION_DIM, OBS_KEYS, TASKS, RobomimicEnv, base_task, obs_dim, robosuite_version

LEVEL_VALUES = {"better": 3.0, "okay": 2.0, "worse": 1.0, "random": 0.0}
LEVEL_INDEX = {"better": 0, "okay": 1, "worse": 2}  # quality_level in the store: 0 = best


class RobomimicFileError(ArtifactError):
    """A Robomimic hdf5 file is missing, or lacks a group, key or attribute, or has wrong dims."""


@dataclass
class FileDemo:
    name: str
    obs: np.ndarray  # (T, d): Robomimic's keys concatenated in OBS_KEYS order
    actions: np.ndarray
    rewards: np.ndarray  # sparse task reward
    dones: np.ndarray
    states: np.ndarray | None
    level: str
    operator: str


# ------------------------------------------------------------------ writing


def write_robomimic_hdf5(path: Path | str, demos: list, env_args: str, task: str) -> Path:
    """Write demonstrations (pipeline.collect.robomimic_mh.Demo) in Robomimic's layout, with level
    and operator masks. Written to a temporary sibling and renamed when complete."""
    import h5py

    path = Path(path)
    masks: dict[str, list[str]] = {}
    with atomic_file(path) as tmp, h5py.File(tmp, "w") as f:
        data = f.create_group("data")
        for i, demo in enumerate(demos):
            name = f"demo_{i}"
            g = data.create_group(name)
            g.attrs["num_samples"] = len(demo)
            for key in OBS_KEYS:
                g.create_dataset(f"obs/{key}", data=demo.obs[key][:-1])
                g.create_dataset(f"next_obs/{key}", data=demo.obs[key][1:])
            g.create_dataset("actions", data=demo.actions)
            g.create_dataset("rewards", data=demo.rewards)
            dones = np.zeros(len(demo), dtype=np.int64)
            dones[-1] = int(demo.success[-1])
            g.create_dataset("dones", data=dones)
            g.create_dataset("states", data=demo.states)
            for key in (demo.level, demo.operator):
                masks.setdefault(key, []).append(name)
        data.attrs["total"] = int(sum(len(d) for d in demos))
        data.attrs["env_args"] = env_args
        data.attrs["generator"] = f"pipeline.collect.robomimic_mh scripted operators ({task})"
        for key, names in masks.items():
            f.create_dataset(f"mask/{key}", data=np.array(names, dtype="S"))
    return path


# ------------------------------------------------------------------ reading


def _require(node, key: str, path: Path, where: str):
    if key not in node:
        raise RobomimicFileError(f"{path}: missing {where}{key!r} (Robomimic layout: data/demo_<i>/obs/<key>, "
                                 "actions, rewards, dones, states; mask/<filter key>)")
    return node[key]


@contextmanager
def _hdf5_file(path: Path):
    """The file open for reading; h5py's OSError (not HDF5, truncated, a damaged dataset) names it."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            yield f
    except OSError as err:
        raise RobomimicFileError(f"{path}: not a readable HDF5 file (truncated, damaged or another format): {err}") from None


def _decode(names) -> list[str]:
    return [n.decode() if isinstance(n, bytes) else str(n) for n in names]


def demo_levels(f, path: Path) -> dict[str, tuple[str, str]]:
    """demo name -> (level, operator) from the MH masks; a PH file (no level masks) is all ``better``."""
    out: dict[str, tuple[str, str]] = {}
    masks = f["mask"] if "mask" in f else {}
    for level in LEVEL_INDEX:
        if level in masks:
            for name in _decode(masks[level][()]):
                out[name] = (level, level)
    for key in masks:
        if "_operator_" in key and key.split("_operator_")[0] in LEVEL_INDEX:
            for name in _decode(masks[key][()]):
                out[name] = (key.split("_operator_")[0], key)
    return out


def read_robomimic_hdf5(path: Path | str, task: str, filter_key: str | None = None) -> tuple[list[FileDemo], dict]:
    """Every demo of ``path`` (only those of ``mask/<filter_key>`` when given), validated against
    ``task``'s low-dim layout; returns the demos and the file's env_args."""
    path = Path(path)
    if not path.is_file():
        raise RobomimicFileError(f"{path}: Robomimic hdf5 file not found (set robomimic.hdf5_paths.{base_task(task)})")
    with _hdf5_file(path) as f:
        data = _require(f, "data", path, "group ")
        env_args = json.loads(data.attrs["env_args"]) if "env_args" in data.attrs else {}
        if env_args and env_args.get("env_name") != TASKS[base_task(task)]:
            raise RobomimicFileError(f"{path}: data.attrs['env_args'] is for {env_args.get('env_name')!r}, "
                                     f"task {task} needs {TASKS[base_task(task)]!r}")
        names = sorted(data.keys(), key=lambda n: int(n.split("_")[-1]) if n.split("_")[-1].isdigit() else n)
        if filter_key is not None:
            masks = _require(f, "mask", path, "group ")
            names = _decode(_require(masks, filter_key, path, "filter key mask/")[()])
        if not names:
            raise RobomimicFileError(f"{path}: no demonstrations under data/" + (f" in mask/{filter_key}" if filter_key else ""))
        levels = demo_levels(f, path)
        demos = [_read_demo(data, name, path, task, levels) for name in names]
    return demos, env_args


def _read_demo(data, name: str, path: Path, task: str, levels: dict) -> FileDemo:
    g = _require(data, name, path, "demo data/")
    obs_group = _require(g, "obs", path, f"group data/{name}/")
    parts = [np.asarray(_require(obs_group, key, path, f"obs key data/{name}/obs/")[()], dtype=np.float64)
             for key in OBS_KEYS]
    obs = np.concatenate([p.reshape(len(p), -1) for p in parts], axis=1)
    if obs.shape[1] != obs_dim(task):
        raise RobomimicFileError(f"{path}: data/{name}/obs has {obs.shape[1]} dims over {list(OBS_KEYS)}, "
                                 f"{task} needs {obs_dim(task)}")
    actions = np.asarray(_require(g, "actions", path, f"data/{name}/")[()], dtype=np.float64)
    rewards = np.asarray(_require(g, "rewards", path, f"data/{name}/")[()], dtype=np.float64)
    dones = np.asarray(_require(g, "dones", path, f"data/{name}/")[()]).astype(bool)
    states = np.asarray(g["states"][()], dtype=np.float64) if "states" in g else None
    if actions.ndim != 2 or actions.shape[1] != 7:
        raise RobomimicFileError(f"{path}: data/{name}/actions has shape {actions.shape}, expected (T, 7)")
    lengths = {"obs": len(obs), "actions": len(actions), "rewards": len(rewards), "dones": len(dones)}
    if len(set(lengths.values())) != 1:
        raise RobomimicFileError(f"{path}: data/{name} lengths disagree: {lengths}")
    arrays = {**{f"obs/{key}": part for key, part in zip(OBS_KEYS, parts)}, "actions": actions, "rewards": rewards,
              **({"states": states} if states is not None else {})}
    bad = [key for key, values in arrays.items() if not np.isfinite(values).all()]
    if bad:
        raise RobomimicFileError(f"{path}: data/{name}/{bad[0]} contains NaN or inf")
    level, operator = levels.get(name, ("better", "better"))
    return FileDemo(name, obs, actions, rewards, dones, states, level, operator)


# ------------------------------------------------------------------ the teacher and the store


def dense_from_states(task: str, demos: list[FileDemo], seed: int) -> list[tuple[float, np.ndarray]]:
    """Per demo: robosuite's shaped reward of the first state, and of every step's successor state
    (states[t+1]; the last step reuses the final state's since next states are not stored)."""
    # states are set, never stepped: the horizon only has to cover the longest demo
    env = RobomimicEnv(task, seed=seed, max_steps=max((len(d.actions) for d in demos), default=1))
    env.reset()
    size = len(env.sim_state())
    out = []
    for demo in demos:
        if demo.states is None:
            raise RobomimicFileError(f"data/{demo.name}: no states, so dense rewards cannot be rebuilt; "
                                     "set robomimic.oracle: sparse")
        if demo.states.shape[1] != size:
            raise RobomimicFileError(
                f"data/{demo.name}/states has {demo.states.shape[1]} dims but robosuite "
                f"{TASKS[base_task(task)]} here has {size} (a file from another robosuite version): dense "
                "rewards cannot be rebuilt; set robomimic.oracle: sparse")
        shaped = np.empty(len(demo.states))
        for t, state in enumerate(demo.states):
            env.sim.set_state_from_flattened(state)
            env.sim.forward()
            shaped[t] = env.env.reward(None)
        out.append((float(shaped[0]), np.append(shaped[1:], shaped[-1])))
    env.close()
    return out


def oracle_rewards(oracle: str, level: str, sparse: np.ndarray, dense: np.ndarray | None, dense_start: float) -> np.ndarray:
    """Per-step teacher reward of one trajectory (see the module docstring)."""
    if oracle == "sparse":
        return sparse.astype(np.float64)
    progress = np.diff(dense, prepend=dense_start)
    if oracle == "dense_progress":
        return progress
    return LEVEL_VALUES[level] + progress


def demos_to_target(task: str, demos: list[FileDemo], oracle: str, segment_length: int, num_segments: int,
                    seed: int) -> dict[str, np.ndarray]:
    """Flatten demos into the target schema (with ``quality_level``, ``operator_id``,
    ``env_rewards`` and ``dense_rewards``) and draw the candidate segments."""
    from pipeline.collect.scripted import sample_segments

    if oracle == "sparse":
        starts, dense = [0.0] * len(demos), [np.zeros(len(d.actions)) for d in demos]
    else:
        starts, dense = map(list, zip(*dense_from_states(task, demos, seed)))
    operators = sorted({d.operator for d in demos})
    lengths = np.array([len(d.actions) for d in demos])
    ends = np.cumsum(lengths) - 1
    terminals = np.concatenate([d.dones for d in demos])
    timeouts = np.zeros(lengths.sum(), dtype=bool)
    timeouts[ends[[not d.dones[-1] for d in demos]]] = True
    episode_id = np.repeat(np.arange(len(demos), dtype=np.int64), lengths)
    arrays = {
        "observations": np.concatenate([d.obs for d in demos]).astype(np.float32),
        "actions": np.concatenate([d.actions for d in demos]).astype(np.float32),
        "rewards": np.concatenate([oracle_rewards(oracle, d.level, d.rewards, r, s)
                                   for d, r, s in zip(demos, dense, starts)]).astype(np.float32),
        "success": np.concatenate([d.rewards > 0 for d in demos]),
        "terminals": terminals,
        "timeouts": timeouts,
        "episode_id": episode_id,
        "quality_level": np.repeat([LEVEL_INDEX[d.level] for d in demos], lengths).astype(np.int64),
        "operator_id": np.repeat([operators.index(d.operator) for d in demos], lengths).astype(np.int64),
        "env_rewards": np.concatenate([d.rewards for d in demos]).astype(np.float32),
        "dense_rewards": np.concatenate(dense).astype(np.float32),
    }
    rng = np.random.default_rng(seed)
    arrays["segment_start"] = sample_segments(episode_id, segment_length, num_segments, rng, "robomimic.num_segments")
    return arrays


def file_summary(demos: list[FileDemo]) -> list[dict]:
    """Demos, success rate and mean length per level and operator (store attributes)."""
    rows = []
    for group in [*LEVEL_INDEX, *sorted({d.operator for d in demos} - set(LEVEL_INDEX))]:
        mine = [d for d in demos if group in (d.level, d.operator)]
        if mine:
            rows.append({"group": group, "demos": len(mine),
                         "success_rate": float(np.mean([bool((d.rewards > 0).any()) for d in mine])),
                         "mean_length": float(np.mean([len(d.actions) for d in mine]))})
    return rows


def hdf5_target(task: str, path: Path, cfg, collector: str, filter_key: str | None = None) -> tuple[dict, dict]:
    """A Robomimic hdf5 file -> the target store's arrays and attributes."""
    rm = cfg.robomimic
    demos, env_args = read_robomimic_hdf5(path, task, filter_key)
    arrays = demos_to_target(task, demos, rm.oracle, rm.segment_length, rm.num_segments, cfg.seed)
    attrs = {
        "task": task,
        "env": f"robosuite-{robosuite_version()}-{env_args.get('env_name', '?')}-Panda-OSC_POSE-20Hz",
        "collector": collector,
        "hdf5": str(path),
        "filter_key": filter_key,
        "segment_length": rm.segment_length,
        "obs_dim": obs_dim(task),
        "action_dim": ACTION_DIM,
        "seed": cfg.seed,
        "num_episodes": len(demos),
        "oracle": rm.oracle,
        "operators": sorted({d.operator for d in demos}),
        "levels": file_summary(demos),
    }
    return arrays, attrs


def collect_robomimic_hdf5(task: str, cfg) -> tuple[dict[str, np.ndarray], dict]:
    """Collector ``robomimic_hdf5``: a user's real ``low_dim.hdf5`` (MH or PH) -> the target store."""
    rm = cfg.robomimic
    key = base_task(task)
    if key not in rm.hdf5_paths:
        raise RobomimicFileError(f"robomimic.hdf5_paths.{key} is not set: the robomimic_hdf5 collector needs the "
                                 f"path of {task}'s low_dim.hdf5 (e.g. robomimic.hdf5_paths: {{{key}: path/to/low_dim.hdf5}})")
    return hdf5_target(task, Path(rm.hdf5_paths[key]), cfg, collector="robomimic_hdf5", filter_key=rm.filter_key)
