"""Robomimic side (issue 7): robosuite envs, scripted MH operators, the hdf5 layout and importer,
the teacher's rewards and the Square source; real simulators with tiny budgets."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from pipeline.artifacts import read_store, write_store
from pipeline.collect.robomimic_hdf5 import (LEVEL_VALUES, RobomimicFileError, dense_from_states, demos_to_target,
                                             read_robomimic_hdf5, write_robomimic_hdf5)
from pipeline.collect.robomimic_mh import generate_demos, operator_styles
from pipeline.config import ConfigError
from pipeline.envs.robomimic import OBJECT_KEYS, OBS_KEYS, RobomimicEnv, base_task, obs_dim
from pipeline.suites import suite_for
from tests.conftest import tiny_config

LINGER = tiny_config().robomimic.linger  # the quick profile's


@pytest.fixture(scope="module")
def lift_demos():
    """One demo of each Lift operator at the better and worse levels (4 demos, ~1000 steps)."""
    return generate_demos("lift-mh", demos_per_operator=1, horizon=300, seed=0, linger=LINGER, levels=("better", "worse"))


@pytest.fixture(scope="module")
def lift_file(lift_demos, tmp_path_factory):
    demos, env_args = lift_demos
    return write_robomimic_hdf5(tmp_path_factory.mktemp("rm") / "low_dim.hdf5", demos, env_args, "lift-mh")


@pytest.mark.parametrize("task,dims", [("lift-mh", 49), ("can-mh", 53), ("square-mh", 53)])
def test_env_has_robomimic_layout(task, dims):
    env = RobomimicEnv(task, seed=0, max_steps=3)
    obs = env.reset()
    assert obs.shape == (dims,) == (obs_dim(task),) and env.action_dim == 7
    # the relative object features are filled at reset (robosuite 1.5 leaves them zero otherwise)
    assert np.abs(obs[7:10]).sum() > 0.01
    # the suite's hand/object layout (cpa_rank's shared descriptors) picks the eef and object positions
    hand, obj = suite_for(task).hand_object_layout(task)
    np.testing.assert_allclose(obs[hand], env.raw["robot0_eef_pos"], rtol=1e-6)
    np.testing.assert_allclose(obs[obj], env.raw[OBJECT_KEYS[base_task(task)][0]], rtol=1e-6)
    step = env.step(np.full(7, 5.0))  # clipped into [-1, 1]
    assert step.obs.shape == (dims,) and not step.success and step.reward == 0.0
    assert 0.0 <= step.dense_reward <= 1.0
    env.step(np.zeros(7))
    assert env.step(np.zeros(7)).truncated  # horizon from params
    env.close()


def test_proficiency_levels_differ(lift_demos):
    demos, _ = lift_demos
    better = [d for d in demos if d.level == "better"]
    worse = [d for d in demos if d.level == "worse"]
    assert all(d.success.any() for d in better)
    assert np.mean([len(d) for d in worse]) > 2 * np.mean([len(d) for d in better])
    assert {d.operator for d in demos} == {s.name for s in operator_styles(("better", "worse"))}


def test_hdf5_round_trip_and_target_store(lift_demos, lift_file, tmp_path):
    demos, _ = lift_demos
    with h5py.File(lift_file) as f:
        assert f["data"].attrs["total"] == sum(len(d) for d in demos)
        assert sorted(f["data/demo_0/obs"]) == sorted(OBS_KEYS)
        assert f["data/demo_0/next_obs/robot0_eef_pos"].shape == (len(demos[0]), 3)
        assert set(f["mask"]) >= {"better", "worse", "better_operator_1", "worse_operator_2"}
    read, env_args = read_robomimic_hdf5(lift_file, "lift-mh")
    assert env_args["env_name"] == "Lift" and [d.level for d in read] == [d.level for d in demos]
    assert np.allclose(read[0].actions, demos[0].actions)
    # dense rewards rebuilt from the recorded states match the ones seen while recording (up to
    # the one physics substep by which MuJoCo's positions lag after env.step)
    start, shaped = dense_from_states("lift-mh", read[:1], seed=0)[0]
    assert np.allclose(shaped[:-1], demos[0].dense[:-1], atol=5e-3)
    only_worse, _ = read_robomimic_hdf5(lift_file, "lift-mh", filter_key="worse")
    assert {d.level for d in only_worse} == {"worse"}

    arrays = demos_to_target("lift-mh", read, "proficiency", segment_length=20, num_segments=30, seed=0)
    store = read_store(write_store(tmp_path / "t.zarr", "target", arrays, {
        "task": "lift-mh", "segment_length": 20, "obs_dim": 49, "action_dim": 7, "collector": "test"}), "target")
    level = store["quality_level"]
    # proficiency teacher: any 20-step segment of a better demo beats any of a worse one
    seg = store["rewards"][store["segment_start"][:, None] + np.arange(20)].sum(axis=1)
    lv = level[store["segment_start"]]
    assert seg[lv == 0].min() > seg[lv == 2].max()
    assert np.isclose(arrays["rewards"][0] - LEVEL_VALUES["better"], arrays["dense_rewards"][0] - start, atol=1e-5)
    assert store["terminals"].sum() == sum(d.success[-1] for d in demos)


def _tiny_file(path, drop=None, env_name="Lift"):
    with h5py.File(path, "w") as f:
        g = f.create_group("data/demo_0")
        dims = {"object": 10, "robot0_joint_pos": 7, "robot0_joint_pos_cos": 7, "robot0_joint_pos_sin": 7,
                "robot0_joint_vel": 7, "robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2,
                "robot0_gripper_qvel": 2}
        for key, dim in dims.items():
            if key != drop:
                g.create_dataset(f"obs/{key}", data=np.zeros((5, dim)))
        g.create_dataset("actions", data=np.zeros((5, 7)))
        g.create_dataset("rewards", data=np.r_[np.zeros(4), 1.0])
        g.create_dataset("dones", data=np.r_[np.zeros(4), 1])
        f["data"].attrs["env_args"] = f'{{"env_name": "{env_name}", "type": 1}}'
        f.create_dataset("mask/train", data=np.array([b"demo_0"]))
    return path


def test_importer_reads_a_small_file_and_names_what_is_missing(tmp_path):
    demos, _ = read_robomimic_hdf5(_tiny_file(tmp_path / "ok.hdf5"), "lift-mh", filter_key="train")
    assert demos[0].obs.shape == (5, 49) and demos[0].level == "better"  # no level masks: PH
    arrays = demos_to_target("lift-mh", demos, "sparse", segment_length=3, num_segments=3, seed=0)  # all 3 windows
    assert arrays["rewards"].tolist() == [0, 0, 0, 0, 1] and arrays["success"][-1]
    with pytest.raises(RobomimicFileError, match="robot0_eef_pos"):
        read_robomimic_hdf5(_tiny_file(tmp_path / "a.hdf5", drop="robot0_eef_pos"), "lift-mh")
    with pytest.raises(RobomimicFileError, match="mask/.*'valid'"):
        read_robomimic_hdf5(tmp_path / "ok.hdf5", "lift-mh", filter_key="valid")
    with pytest.raises(RobomimicFileError, match="PickPlaceCan"):
        read_robomimic_hdf5(_tiny_file(tmp_path / "b.hdf5", env_name="Lift"), "can-mh")
    with pytest.raises(RobomimicFileError, match="53"):  # Lift's 10-dim object in a Can task
        read_robomimic_hdf5(_tiny_file(tmp_path / "c.hdf5", env_name="PickPlaceCan"), "can-mh")
    with pytest.raises(RobomimicFileError, match="not found"):
        read_robomimic_hdf5(tmp_path / "missing.hdf5", "lift-mh")
    with pytest.raises(RobomimicFileError, match="no states"):  # the proficiency teacher needs states
        demos_to_target("lift-mh", demos, "proficiency", segment_length=3, num_segments=4, seed=0)


def test_config_accepts_robomimic_task_names():
    cfg = tiny_config(sources=["square-mh"], targets=["can-mh", "lift-mh"], runs={},
                      labels={"num_labels_by_target": {"can-mh": 500}})
    assert cfg.targets == ("can-mh", "lift-mh") and cfg.robomimic.segment_length == 100
    with pytest.raises(ConfigError, match="Robomimic task"):
        tiny_config(targets=["bottle-mh"])
    with pytest.raises(ConfigError, match="every horizon must be >= segment_length=100"):
        tiny_config(robomimic={"horizons": {"lift": 50, "can": 500, "square": 800}})
    with pytest.raises(ConfigError, match=r"horizons must give lift, can and square, got \['lift'\]"):
        tiny_config(robomimic={"horizons": {"lift": 400}})  # a name-keyed map: replaced whole, not merged


def test_hdf5_collector_needs_a_path():
    from pipeline.collect.robomimic_hdf5 import collect_robomimic_hdf5

    cfg = tiny_config(targets=["can-mh"], runs={}, robomimic={"collector": "robomimic_hdf5"})
    with pytest.raises(RobomimicFileError, match="robomimic.hdf5_paths.can"):
        collect_robomimic_hdf5("can-mh", cfg)


@pytest.mark.slow
def test_square_operator_and_source(tmp_path):
    from pipeline.collect.robomimic_source import collect_robomimic_source

    cfg = tiny_config(sources=["square-mh"], runs={}, robomimic={
        "demos_per_operator": 1, "levels": ["better"], "source_best": 2, "source_random": 1})
    arrays, attrs = collect_robomimic_source("square-mh", cfg)
    store = read_store(write_store(tmp_path / "s.zarr", "source", arrays, attrs), "source")
    assert store["observations"].shape == (3, 100, 53) and store["is_expert"].tolist() == [True, True, False]
    # proficiency teacher: both demos beat the random trajectory
    assert store["returns"][:2].min() > store["returns"][2] + 90
    assert store["label"][1:].tolist() == [0.0, 0.0] and store["label"][0] in (0.0, 0.5)  # best first


def test_square_grasp_closes_across_the_handle():
    from pipeline.collect.robomimic_mh import YAW_RANGE, _square_yaws

    for nut_yaw in np.linspace(-np.pi, np.pi, 25):
        grasp, place = _square_yaws(float(nut_yaw))
        assert YAW_RANGE[0] <= grasp <= YAW_RANGE[1] and YAW_RANGE[0] <= place <= YAW_RANGE[1]
        # the fingers close along the gripper's x axis: across the handle, never along it (a finger
        # inside the nut's hole lands on the peg's top and jams the nut there)
        assert np.isclose((grasp - nut_yaw - np.pi / 2 + 0.1) % np.pi, 0.1)
        final_nut = (nut_yaw + place - grasp) % (2 * np.pi)  # handle back or sideways, never away
        assert min(abs(final_nut - a) for a in (np.pi / 2, np.pi, 3 * np.pi / 2)) < 1e-6


def test_square_better_operators_insert_the_nut():
    """One demo of each better Square operator succeeds, within ~200 steps (~5 s)."""
    demos, _ = generate_demos("square-mh", demos_per_operator=1, horizon=250, seed=0, linger=LINGER, levels=("better",))
    assert [bool(d.success.any()) for d in demos] == [True, True]


def test_can_better_operators_place_the_can_clear_of_the_dividers():
    """One demo of each better Can operator succeeds within ~150 steps (~5 s); the can stands in its
    bin quadrant (x > 0.1, y > 0.28), clear of the dividers on which it used to land (above the
    success height) when the drop point was at (0.13, 0.32)."""
    demos, _ = generate_demos("can-mh", demos_per_operator=1, horizon=200, seed=0, linger=LINGER, levels=("better",))
    assert [bool(d.success.any()) for d in demos] == [True, True]
    for demo in demos:
        can = demo.obs["object"][-1][:3]
        assert can[0] > 0.1 + 0.033 and can[1] > 0.28 + 0.033 and can[2] < 0.9
        assert len(demo) < 180
