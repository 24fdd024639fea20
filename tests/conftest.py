"""Shared fixtures: tiny real configs and a repository root."""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipeline.artifacts import Store, segment_steps
from pipeline.config import Config, load_params, parse_config
from pipeline.labels.teacher import pair_labels
from pipeline.profiles import merge_params

REPO = Path(__file__).resolve().parents[1]
# the quick profile (the committed params.yaml, key for key); not params.yaml itself, which
# `pearl profile paper` or `dvc exp run -S` may have changed in a working copy
QUICK_PROFILE = REPO / "profiles" / "quick.yaml"
# unit-test budgets on top of the quick profile; every other value is the quick profile's
TINY = {
    "source": {"num_trajectories": 4, "segment_length": 20},
    "target": {
        "episode_length": 60,
        "segment_length": 20,
        "num_segments": 30,
        "scripted": {"random_action_probs": [0.0, 0.3], "episodes_per_level": 1, "random_episodes": 1},
        "curriculum": {"random_episodes": 1, "episodes": 4, "query_every": 2, "query_window": 2},
    },
    "labels": {"random_prior": {"anchor_episodes": 2, "rollout_length": 60},
               "cpa_rank": {"anchor_episodes": 2, "rollout_length": 60}},
    # eager IQL: compiling costs ~20 s per model shape on this CPU; tests/test_iql_compile.py covers it;
    # one thread (the stages' subprocesses too), and 2 seeds per cell keep the suite's time
    "iql": {"compile": False, "threads": 1},
    "pt": {"threads": 1},
    "eval": {"workers": 1},  # in-process environments (tests/test_evaluate.py covers worker processes)
    "control": {"seeds": 2},
}


@pytest.fixture
def repo_root() -> Path:
    return REPO


@cache
def _quick_params() -> dict[str, Any]:
    return load_params(QUICK_PROFILE)


def tiny_params(**overrides) -> dict[str, Any]:
    """The quick profile with TINY and then ``overrides`` deep-merged in (the profiles' merge rule:
    sections merge key by key, lists and name-keyed maps such as ``runs`` replace whole)."""
    quick = _quick_params()
    columns = [{**column, "seeds": 2} for column in quick["columns"]]
    return merge_params(merge_params(quick, {**TINY, "columns": columns}), overrides)


def tiny_config(**overrides) -> Config:
    """A real config: the quick profile with budgets small enough for unit tests, plus ``overrides``,
    e.g. ``tiny_config(iql={"steps": 3}).iql`` for one section."""
    return parse_config(tiny_params(**overrides), origin="tiny config (profiles/quick.yaml + overrides)")


def oracle_pairs(target: Store, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``count`` random distinct pairs of a target store's segments and their scripted labels:
    ``(first, second, oracle)``, as a labels stage would write them."""
    returns = target["rewards"][segment_steps(target)].sum(-1)
    rng = np.random.default_rng(seed)
    first = rng.integers(0, len(returns), count)
    second = (first + rng.integers(1, len(returns), count)) % len(returns)
    return first, second, pair_labels(returns[first], returns[second])


@pytest.fixture
def tiny_cfg() -> Config:
    return tiny_config()


@pytest.fixture(scope="module")
def tmp_cfg_source():
    """One tiny real faucet-close source collection, shared by a test module."""
    from pipeline.collect.source import collect_source

    return collect_source("faucet-close", tiny_config().source, seed=0)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread in every test: OpenMP spin-waits make 2 threads on a busy 2-core machine
    ~20x slower than 1, and batched-vs-single-seed comparisons stay on one reduction order."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# ------------------------------------------------------------------ off-screen rendering
# Tests marked ``render`` draw frames through MuJoCo's off-screen GL backend. Without its system
# library (a fresh machine without libosmesa6, where `make test` could not install it: no root, no
# apt) they are skipped with the reason printed, never failed. PEARL_OSMESA_LIB names the library
# looked up (default OSMesa); a test of this check points it at a library that does not exist.


def render_library_missing() -> str | None:
    """Why the render tests cannot run here, or None when MuJoCo's GL backend library is present."""
    import ctypes.util
    import os

    import torch

    backend = os.environ.get("MUJOCO_GL", "").strip().lower() or ("egl" if torch.cuda.is_available() else "osmesa")
    if backend == "egl":
        return None if ctypes.util.find_library("EGL") else "libEGL is missing (MUJOCO_GL=egl): install libegl1"
    if ctypes.util.find_library(os.environ.get("PEARL_OSMESA_LIB", "OSMesa")):
        return None
    return ("libOSMesa is missing (off-screen rendering on CPU): install it with `apt-get install libosmesa6` "
            "(`make test` does so when run as root)")


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "render: renders frames off-screen (needs libOSMesa on CPU, libEGL with MUJOCO_GL=egl)")


def pytest_runtest_setup(item) -> None:
    if item.get_closest_marker("render") is not None:
        reason = render_library_missing()
        if reason:
            pytest.skip(reason)


# The slowest files first (seconds on a quiet 2-core host, `make test`'s --durations=0): pytest-xdist's
# `--dist loadfile` hands files to its workers in collection order, alphabetical by default, which
# left the two slowest (the study queue and the Ray cluster) to the end and one worker idle for
# ~2 minutes. Longest-first balances the two workers. A name missing here only costs balance.
SLOW_FILES_FIRST = ("test_e2e.py", "test_study_ray.py", "test_studies.py", "test_atomic_outputs.py",
                    "test_task_similarity.py", "test_pebble.py", "test_suites.py", "test_robomimic.py")


def pytest_collection_modifyitems(session, config, items) -> None:
    rank = {name: i for i, name in enumerate(SLOW_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order within a file kept
