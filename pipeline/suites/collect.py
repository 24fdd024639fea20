"""Collect a task's source or target store with its suite's collectors (the ``source`` and ``target``
stages and the label-accuracy harness). The collectors are the suites' ``"module:function"``
strings, imported here only, so only these callers' DVC deps list the collector modules."""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Callable

from pipeline.config import ConfigError
from pipeline.suites import suite_for


def _load(builder: str) -> Callable:
    module, _, function = builder.partition(":")
    return getattr(importlib.import_module(module), function)


def collect_source(task: str, cfg) -> tuple[dict, dict]:
    """The source store's arrays and attributes (``attrs["params"]``: what made them)."""
    return _load(suite_for(task).source_collector)(task, cfg)


def collect_target(task: str, cfg, out: Path, data_dir: Path) -> tuple[dict, dict]:
    """The target store's arrays and attributes, by the collector the params select for ``task``'s
    suite. ``out``: the store being made (PEBBLE checkpoints beside it); ``data_dir``: side files."""
    suite = suite_for(task)
    name = suite.target_collector(cfg)
    if name not in suite.target_collectors:
        raise ConfigError(f"{suite.title} task {task}: collector {name!r} is not one of {sorted(suite.target_collectors)}")
    return _load(suite.target_collectors[name])(task, cfg, out, data_dir)
