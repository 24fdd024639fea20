"""Scripted Robomimic MH operators: success rate and length per proficiency level, and env steps/s.

    python benchmarks/robomimic_demos.py --demos 3 --tasks lift-mh can-mh square-mh

Writes reports/benchmarks/robomimic_demos.json. Throughput is measured in this process, per task,
with the demonstrator's overhead included (the simulator dominates). Horizons come from
``robomimic.horizons`` of the params file (as the ``scripted_mh`` collector uses them).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from pipeline.collect.robomimic_mh import LEVELS, generate_demos
from pipeline.config import load_config
from pipeline.envs.robomimic import base_task


def measure(task: str, demos_per_operator: int, seed: int, horizon: int) -> dict:
    start = time.perf_counter()
    demos, _ = generate_demos(task, demos_per_operator, horizon, seed)
    seconds = time.perf_counter() - start
    steps = sum(len(d) for d in demos)
    levels = {}
    for level in LEVELS:
        mine = [d for d in demos if d.level == level]
        levels[level] = {"demos": len(mine), "success_rate": float(np.mean([d.success.any() for d in mine])),
                         "mean_length": float(np.mean([len(d) for d in mine]))}
    return {"levels": levels, "env_steps": steps, "seconds": round(seconds, 1),
            "steps_per_second": round(steps / seconds, 1), "horizon": horizon}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--demos", type=int, default=3, help="demos per operator (2 operators per level)")
    parser.add_argument("--tasks", nargs="+", default=["lift-mh", "can-mh", "square-mh"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--params", type=Path, default=Path("params.yaml"), help="robomimic.horizons from here")
    parser.add_argument("--out", type=Path, default=Path("reports/benchmarks/robomimic_demos.json"))
    args = parser.parse_args()
    horizons = load_config(args.params).robomimic.horizons
    result = {"demos_per_operator": args.demos, "seed": args.seed, "params": str(args.params),
              "tasks": {task: measure(task, args.demos, args.seed, horizons[base_task(task)]) for task in args.tasks}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    for task, row in result["tasks"].items():
        levels = ", ".join(f"{k} {v['success_rate']:.2f} ({v['mean_length']:.0f} steps)" for k, v in row["levels"].items())
        print(f"{task}: {levels}; {row['steps_per_second']} steps/s")


if __name__ == "__main__":
    main()
