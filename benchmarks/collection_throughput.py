"""Scripted collector throughput (env steps/s) and peak memory, written to reports/benchmarks/.

Usage: python benchmarks/collection_throughput.py [--task window-open] [--episodes 10]
Also reports the raw simulator rate (zero actions, no policy, no recording) measured in the same
process, so the collector's overhead is a ratio, not a machine-dependent wall time.
"""

from __future__ import annotations

import json
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np
import typer

from pipeline.collect.scripted import collect_scripted
from pipeline.config import parse_config
from pipeline.envs.metaworld import MetaWorldEnv


def raw_sim_rate(task: str, steps: int) -> float:
    env = MetaWorldEnv(task, seed=0)
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        if env.step(np.zeros(4, np.float32)).truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def main(task: str = "window-open", episodes: int = 10, out: Path = Path("reports/benchmarks/collection.json")) -> None:
    cfg = parse_config({"target": {"scripted": {"random_action_probs": [0.0, 0.2], "episodes_per_level": episodes // 2, "random_episodes": 0}}})
    start = time.perf_counter()
    arrays, _ = collect_scripted(task, cfg.target, seed=0)
    elapsed = time.perf_counter() - start
    tracemalloc.start()  # a second, traced run for the Python-heap peak (tracing slows it down)
    collect_scripted(task, cfg.target, seed=0)
    _, peak_py = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    steps = len(arrays["actions"])
    raw = raw_sim_rate(task, steps=min(steps, 5000))
    result = {
        "task": task,
        "episodes": episodes,
        "env_steps": steps,
        "collector_steps_per_s": steps / elapsed,
        "raw_sim_steps_per_s": raw,
        "collector_over_raw": (steps / elapsed) / raw,
        "peak_python_alloc_mb": peak_py / 2**20,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    typer.run(main)
