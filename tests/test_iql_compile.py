"""The compiled IQL update (``iql.compile``) against the eager one, on a tiny real window-open dataset."""

from __future__ import annotations

import pytest
import torch
from torch._dynamo.utils import counters

from pipeline.collect.scripted import collect_scripted
from pipeline.rl.iql import BatchedIQL, SeedBatcher, offline_data
from pipeline.runners.policy import resolve_rewards
from tests.conftest import tiny_config

TASK = "window-open"


@pytest.mark.parametrize("matmul_dtype", ["float32", "bfloat16"])
def test_compiled_update_matches_eager(matmul_dtype):
    """Four steps of two seeds with dropout and the cosine actor rate (it reaches 0 at the last
    step): every loss, parameter and optimiser tensor agrees to float tolerance, and the step
    compiles once (one graph, no recompilation per step). With bfloat16 products too: both round
    the same inputs, so they agree as closely."""
    cfg = tiny_config(target={"episode_length": 40, "segment_length": 10, "num_segments": 10,
                              "scripted": {"random_action_probs": [0.0, 0.5], "episodes_per_level": 1, "random_episodes": 1}},
                      iql={"hidden": [16, 16], "batch_size": 8, "steps": 4, "dropout": 0.1, "actor_schedule": "cosine", "compile": False,
                           "matmul_dtype": matmul_dtype})
    arrays = collect_scripted(TASK, cfg.target, seed=0)[0]
    seeds = [3, 5]
    data = offline_data(arrays, resolve_rewards("ground-truth", arrays, seeds, cfg.iql)[0], "cpu")
    eager = BatchedIQL(cfg.iql, seeds, 39, 4)
    compiled = BatchedIQL(cfg.iql.model_copy(update={"compile": True}), seeds, 39, 4)
    batcher = SeedBatcher(seeds, len(data), cfg.iql.batch_size)
    for step in range(cfg.iql.steps):
        idx = torch.as_tensor(batcher())
        want, got = eager.update(data, idx), compiled.update(data, idx)
        for name in want:
            assert want[name].shape == (len(seeds),), (name, want[name])  # per-seed values
            torch.testing.assert_close(got[name], want[name], rtol=1e-4, atol=1e-6, msg=f"step {step} {name}")
        if step == 0:
            graphs = counters["stats"]["unique_graphs"]
    assert counters["stats"]["unique_graphs"] == graphs, "the compiled step recompiled after its first call"

    for name, value in eager.state_dict().items():
        torch.testing.assert_close(compiled.state_dict()[name], value, rtol=1e-4, atol=1e-6, msg=name)
    for part in ("actor_opt", "critic_opt", "value_opt"):
        for mine, theirs in zip(getattr(compiled, part).tensors(), getattr(eager, part).tensors()):
            torch.testing.assert_close(mine, theirs, rtol=1e-4, atol=1e-7, msg=part)
    assert float(eager.actor_opt.count) == cfg.iql.steps
    start = BatchedIQL(cfg.iql, seeds, 39, 4).state_dict()
    assert not torch.allclose(start["actor.layers.0.weight"], eager.state_dict()["actor.layers.0.weight"]), "the steps moved nothing"
