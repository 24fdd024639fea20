"""Shared fixtures: tiny real configs and a repository root."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.config import Config, parse_config

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def repo_root() -> Path:
    return REPO


def tiny_config(**overrides) -> Config:
    """A real config with budgets small enough for unit tests."""
    data = {
        "source": {"num_trajectories": 4, "segment_length": 20},
        "target": {
            "episode_length": 60,
            "segment_length": 20,
            "num_segments": 30,
            "scripted": {"random_action_probs": [0.0, 0.3], "episodes_per_level": 1, "random_episodes": 1},
        },
    }
    for key, value in overrides.items():
        data[key] = {**data.get(key, {}), **value} if isinstance(value, dict) else value
    return parse_config(data)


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
