"""The Robomimic suite: robosuite 1.5 Lift / PickPlaceCan / NutAssemblySquare as Robomimic sees them
(pipeline/envs/robomimic.py), named ``<lift|can|square>-<mh|ph>``. Collectors
(pipeline/collect/robomimic.py): scripted MH operators or a real ``low_dim.hdf5``; the teacher is
``robomimic.oracle`` (pipeline/collect/robomimic_hdf5.py). Horizons: ``robomimic.horizons``.
IQL on its targets takes ``iql.robomimic`` (paper Table 4: beta 0.5, actor dropout 0.1)."""

from __future__ import annotations

from pipeline.envs.robomimic import RobomimicEnv, key_slice, robomimic_tasks
from pipeline.suites.base import Suite


class RobomimicSuite(Suite):
    name, title = "robomimic", "Robomimic"
    source_collector = "pipeline.collect.robomimic:source_dataset"
    target_collectors = {
        "scripted_mh": "pipeline.collect.robomimic:scripted_mh_target",
        "robomimic_hdf5": "pipeline.collect.robomimic:file_target",
    }

    def tasks(self) -> tuple[str, ...]:
        return robomimic_tasks()  # names only: robosuite is imported by the first env

    def make_env(self, task: str, seed: int, max_steps: int) -> RobomimicEnv:
        return RobomimicEnv(task, seed=seed, max_steps=max_steps)

    def target_collector(self, cfg) -> str:
        return cfg.robomimic.collector

    def hand_object_layout(self, task: str) -> tuple[slice, slice]:
        return key_slice(task, "robot0_eef_pos"), slice(0, 3)  # the object vector starts with the cube / can / nut position

    def video_frame(self, env: RobomimicEnv, cfg):
        return env.render(camera=cfg.robomimic_camera, size=cfg.size)  # MuJoCo renders at the size asked

    def iql_overrides(self, iql) -> dict:
        return {k: v for k, v in iql.robomimic.model_dump().items() if v is not None}


ROBOMIMIC = RobomimicSuite()
