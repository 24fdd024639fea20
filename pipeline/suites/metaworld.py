"""The Meta-World v3 suite: goal-hidden tasks (pipeline/envs/metaworld.py), scripted experts, and the
scripted / curriculum / PEBBLE target collectors (pipeline/collect/metaworld.py). The teacher is
Meta-World's dense task reward. No IQL overrides (Table 4's shared values are Meta-World's)."""

from __future__ import annotations

from pipeline.envs.metaworld import MetaWorldEnv, ScriptedExpert, available_tasks
from pipeline.suites.base import Suite


class MetaWorldSuite(Suite):
    name, title = "metaworld", "Meta-World"
    source_collector = "pipeline.collect.metaworld:source_dataset"
    target_collectors = {
        "scripted": "pipeline.collect.metaworld:scripted_target",
        "curriculum": "pipeline.collect.metaworld:curriculum_target",
        "pebble": "pipeline.collect.metaworld:pebble_target",
    }

    def tasks(self) -> tuple[str, ...]:
        return available_tasks()  # imports metaworld

    def make_env(self, task: str, seed: int, max_steps: int) -> MetaWorldEnv:
        return MetaWorldEnv(task, seed=seed, max_steps=max_steps)

    def expert(self, task: str) -> ScriptedExpert:
        """The scripted expert the collectors roll out: ``act(env) -> action``."""
        return ScriptedExpert(task)

    def target_collector(self, cfg) -> str:
        return cfg.target.collector

    def hand_object_layout(self, task: str) -> tuple[slice, slice]:
        return slice(0, 3), slice(4, 7)  # every v3 task: hand xyz, gripper, then the first object's xyz

    def video_frame(self, env: MetaWorldEnv, cfg):
        return env.render(camera=cfg.camera, size=cfg.size)


METAWORLD = MetaWorldSuite()
