"""What a task suite provides: the one interface that stages, config validation, evaluation and video ask.

A suite is a family of tasks that share a simulator, an action space and a way to collect data
(Meta-World, Robomimic). Register one in :mod:`pipeline.suites`; see docs/extending.md.

Its environments (from :meth:`Suite.make_env`) offer ``reset() -> obs``, ``step(action) -> Step``
(``obs``, ``reward``, ``success``, ``truncated``), ``reseed(seed)`` (the next reset equals a fresh
env of that seed: evaluation replays episode k of every policy on the same start), ``render``,
``close`` and the observation spec ``obs_dim``, ``action_dim``.

Collectors are named as ``"module:function"`` strings and imported only by
:mod:`pipeline.suites.collect` (the ``source`` and ``target`` stages, the label-accuracy harness), so
listing a suite's tasks imports no simulator and no collector, and the other stages' DVC deps do
not grow with the collectors (tests/test_dvc_deps.py follows the strings into that module). A
source collector is ``(task, cfg) -> (arrays, attrs)``, a target collector ``(task, cfg, out,
data_dir) -> (arrays, attrs)``: ``cfg`` the whole :class:`pipeline.config.Config`, ``out`` the
store being made, ``data_dir`` the root for side files (``data/``). Both put the params they read
in ``attrs["params"]``. The scripted teacher (the preference a label's oracle follows) is the
rewards the collectors store.

Horizons: each suite's collectors read their own episode lengths from their params section
(Meta-World ``target.episode_length`` and ``source.segment_length``, Robomimic
``robomimic.horizons``); evaluation plays ``eval.episode_length`` steps on every suite.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

    from pipeline.config import Config, IQLConfig, VideoConfig


class Suite:
    """One task suite. Subclasses set the class attributes and implement the methods that raise."""

    name: str  # registry key, e.g. "metaworld"
    title: str  # in messages, e.g. "Meta-World"
    source_collector: str  # "module:function"
    target_collectors: dict[str, str]  # collector name (a params value) -> "module:function"

    def tasks(self) -> tuple[str, ...]:
        """Every task name of the suite; names are unique across suites."""
        raise NotImplementedError

    def owns(self, task: str) -> bool:
        return task in self.tasks()

    def make_env(self, task: str, seed: int, max_steps: int) -> Any:
        """A seeded environment of ``task`` whose episodes end after ``max_steps`` steps."""
        raise NotImplementedError

    def target_collector(self, cfg: Config) -> str:
        """The name of the target collector the params select (a key of ``target_collectors``)."""
        raise NotImplementedError

    def video_frame(self, env: Any, cfg: VideoConfig) -> np.ndarray:
        """One ``(cfg.size, cfg.size, 3)`` uint8 frame of the env's current state."""
        raise NotImplementedError

    def hand_object_layout(self, task: str) -> tuple[slice, slice] | None:
        """Where the end effector's and the first object's positions (xyz, metres) sit in the task's
        observation vector, the same two things in every task of the suite: the cross-task
        descriptors of ``labels.cpa_rank.shared_features`` read them. ``None``: no such layout."""
        return None

    def iql_overrides(self, iql: IQLConfig) -> dict[str, Any]:
        """IQL settings that differ on this suite's targets (paper Table 4); none by default."""
        return {}

    def __repr__(self) -> str:
        return f"<suite {self.name}>"
