"""Where a second CPU core goes for IQL: a second torch thread, or a second process. Seed-steps/s of
the compiled update (``train_iql`` itself, the params' IQL shapes) in four layouts, all in this run:

- ``1_process_1_thread``: one process, 1 thread, S seeds batched (the baseline);
- ``1_process_2_threads``: one process, 2 threads, S seeds (what ``iql.threads: 2`` does in a stage);
- ``2_processes_split_seeds``: the S seeds of one run split across two 1-thread processes;
- ``2_processes_2_runs``: two 1-thread processes of S seeds each (two runs at once).

Processes of one layout build and compile their models, then every round starts them together
(a barrier) and times ``steps`` steps; a layout's rate is its seeds x steps over the slowest
process's time, the median over rounds. Layouts run one after another, so compare their ratios
on a quiet machine. Writes reports/benchmarks/iql_processes.json.

Usage: python benchmarks/iql_processes.py [--seeds 5] [--steps 150] [--rounds 3]
"""

from __future__ import annotations

import json
import multiprocessing as mp
import queue
import statistics
from pathlib import Path

import typer

OUT = Path("reports/benchmarks/iql_processes.json")


def _worker(seeds: int, threads: int, steps: int, rounds: int, params: str, barrier, results) -> None:
    """Build one compiled model of ``seeds`` seeds on ``threads`` threads; time ``steps`` steps per round."""
    import torch

    from iql_throughput import Variant, benchmark_config  # benchmarks/ is sys.path[0], in spawned children too
    from pipeline.malloc import retain_freed_memory

    retain_freed_memory()  # as the policy stage
    torch.set_num_threads(threads)
    variant = Variant(benchmark_config(params), seeds, compiled=True, device="cpu")
    times = []
    for _ in range(rounds):
        barrier.wait()
        times.append(variant.time(steps))
    results.put(times)


def run_layout(seeds_per_process: list[int], threads: int, steps: int, rounds: int, params: str) -> dict:
    """Seed-steps/s of processes started together, one per entry of ``seeds_per_process``."""
    ctx = mp.get_context("spawn")
    barrier, results = ctx.Barrier(len(seeds_per_process)), ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(s, threads, steps, rounds, params, barrier, results))
             for s in seeds_per_process]
    for p in procs:
        p.start()
    times = []
    while len(times) < len(procs):  # a process that dies never answers: fail instead of waiting for it
        try:
            times.append(results.get(timeout=5))
        except queue.Empty:
            if any(p.exitcode for p in procs):
                for p in procs:
                    p.kill()
                raise RuntimeError(f"a benchmark process failed (exit codes {[p.exitcode for p in procs]})") from None
    for p in procs:
        p.join()
    slowest = [max(t[r] for t in times) for r in range(rounds)]
    rate = statistics.median(sum(seeds_per_process) * steps / s for s in slowest)
    return {"seeds_per_process": seeds_per_process, "threads_per_process": threads, "seed_steps_per_s": rate}


def main(seeds: int = 5, steps: int = 150, rounds: int = 3, params: str = "params.yaml", out: Path = OUT) -> None:
    half = (seeds + 1) // 2
    layouts = {
        "1_process_1_thread": ([seeds], 1),
        "1_process_2_threads": ([seeds], 2),
        "2_processes_split_seeds": ([half, seeds - half], 1),
        "2_processes_2_runs": ([seeds, seeds], 1),
    }
    measured = {name: run_layout(split, threads, steps, rounds, params) for name, (split, threads) in layouts.items()}
    base = measured["1_process_2_threads"]["seed_steps_per_s"]
    result = {
        "steps_per_round": steps, "rounds": rounds, "seeds": seeds, "cpu_count": mp.cpu_count(),
        "layouts": measured,
        "speedup_over_1_process_2_threads": {k: v["seed_steps_per_s"] / base for k, v in measured.items()},
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    typer.run(main)
