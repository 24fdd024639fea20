"""Task suites behind one interface (:class:`Suite`), and the registry that finds a task's suite.

Stages, config validation, evaluation and video ask :func:`suite_for` and never branch on a suite's
name. Built in: Robomimic (pipeline/suites/robomimic.py) and Meta-World (pipeline/suites/metaworld.py).
To add a suite, write its module and add it to ``BUILT_IN`` below (docs/extending.md, "Add a task
suite"); :func:`register` adds one at run time (the tests' toy suite).
"""

from __future__ import annotations

from pipeline.envs import UnknownTaskError
from pipeline.suites.base import Suite
from pipeline.suites.metaworld import METAWORLD
from pipeline.suites.robomimic import ROBOMIMIC

__all__ = ["BUILT_IN", "Suite", "UnknownTaskError", "check_task", "cross_suite", "register", "suite_for",
           "suite_titles", "suites", "unregister"]

# suite_for asks the suites in this order and takes the first that owns the task. Suites whose task
# list needs no simulator import come first: a Robomimic-only run never imports metaworld, and a
# Meta-World-only run never imports robosuite.
BUILT_IN: tuple[Suite, ...] = (ROBOMIMIC, METAWORLD)
_SUITES: list[Suite] = list(BUILT_IN)


def suites() -> tuple[Suite, ...]:
    return tuple(_SUITES)


def register(suite: Suite) -> Suite:
    """Add ``suite`` after the others; its name and every task name must be new."""
    if any(s.name == suite.name for s in _SUITES):
        raise ValueError(f"a suite named {suite.name!r} is already registered")
    for other in _SUITES:
        shared = sorted(set(suite.tasks()) & set(other.tasks()))
        if shared:
            raise ValueError(f"suite {suite.name!r} repeats tasks of suite {other.name!r}: {', '.join(shared)}")
    _SUITES.append(suite)
    return suite


def unregister(suite: Suite) -> None:
    _SUITES.remove(suite)


def suite_for(task: str) -> Suite:
    """The suite that has ``task``; an unknown name is an error listing every suite's tasks."""
    for suite in _SUITES:
        if suite.owns(task):
            return suite
    listing = "; ".join(f"{s.title} tasks: {', '.join(s.tasks())}" for s in _SUITES)
    raise UnknownTaskError(f"unknown task {task!r}; {listing}")


def check_task(task: str) -> str:
    """``task``, or :class:`UnknownTaskError` when no suite has it."""
    suite_for(task)
    return task


def cross_suite(source: str, target: str) -> bool:
    """Tasks of different suites share no action space: no label method (so no cell) spans them."""
    return suite_for(source) is not suite_for(target)


def suite_titles(*tasks: str) -> str:
    """The suites of ``tasks`` for messages, e.g. ``Meta-World vs Robomimic``."""
    return " vs ".join(sorted({suite_for(task).title for task in tasks}))
