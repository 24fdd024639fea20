"""IQL gradient steps/s for 1 seed vs S seeds batched, next to the machine's matmul throughput, and
the peak memory of the policy stage. Writes reports/benchmarks/iql_throughput.json.

Usage: python benchmarks/iql_throughput.py [--seeds 5] [--steps 100] [--threads 1] [--stage-steps 200]
Both IQL rates come from the same process, so ``seed_steps_ratio`` (batched seed-steps/s over lone
steps/s) is a machine-independent measure of what batching the seeds buys. ``--stage-steps 0``
skips the stage's memory measurement (it needs data/target/window-open.zarr).
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
import typer
import yaml

from pipeline.config import IQLConfig, resolve_device
from pipeline.rl.iql import BatchedIQL, OfflineData, train_iql

TARGET = Path("data/target/window-open.zarr")


def matmul_gflops(device: str, size: int = 1024, reps: int = 20) -> float:
    a = torch.randn(size, size, device=device)
    a @ a
    _sync(device)
    start = time.perf_counter()
    for _ in range(reps):
        a @ a
    _sync(device)
    return 2 * size**3 * reps / (time.perf_counter() - start) / 1e9


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def synthetic_data(seeds: int, n: int, device: str) -> OfflineData:
    """Throughput does not depend on the values: random transitions of Meta-World's shapes."""
    g = torch.Generator().manual_seed(0)
    rand = lambda *shape: torch.rand(*shape, generator=g).to(device)  # noqa: E731
    return OfflineData(rand(n, 39), rand(n, 4) * 2 - 1, rand(n, 39), torch.ones(n, device=device), rand(seeds, n))


def flops_per_seed_step(batch: int = 256, hidden: int = 256, obs: int = 39, act: int = 4) -> float:
    """Matmul FLOPs of one IQL update per seed (backward = 2x forward): target twin Q, value
    fwd+bwd, value fwd, actor fwd+bwd, value on s', twin critic fwd+bwd."""
    mlp = lambda d_in, d_out: 2 * (d_in * hidden + hidden * hidden + hidden * d_out)  # noqa: E731
    per_sample = 2 * mlp(obs + act, 1) + 3 * mlp(obs, 1) + mlp(obs, 1) + 3 * mlp(obs, act) + mlp(obs, 1) + 3 * 2 * mlp(obs + act, 1)
    return per_sample * batch


def iql_rate(seeds: int, steps: int, device: str) -> float:
    """Gradient steps/s (each step updates every seed) after a short warm-up."""
    cfg = IQLConfig(steps=steps + 5)
    model = BatchedIQL(cfg, list(range(seeds)), 39, 4, device)
    data = synthetic_data(seeds, 12_500, device)
    train_iql(model, data, 5, progress=False)
    _sync(device)
    start = time.perf_counter()
    train_iql(model, data, steps, progress=False)
    _sync(device)
    return steps / (time.perf_counter() - start)


def stage_peak_memory(seeds: int, steps: int) -> dict:
    """Run `pearl policy` on the quick target store in a child process; its peak RSS."""
    if not TARGET.exists():
        return {"skipped": f"{TARGET} missing (run `dvc repro target`)"}
    params = yaml.safe_load(Path("params.yaml").read_text())
    params["iql"] = {**params.get("iql", {}), "steps": steps, "eval_interval": steps}
    params["eval"] = {**params.get("eval", {}), "curve_episodes": 2}
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "params.yaml"
        p.write_text(yaml.safe_dump(params))
        cmd = [sys.executable, "-m", "stages.cli", "policy", "--target", str(TARGET), "--rewards", "ground-truth",
               "--seeds", f"0-{seeds - 1}", "--out", f"{tmp}/bench", "--curves", f"{tmp}/curve.tsv", "--params", str(p)]
        start = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode:
            raise RuntimeError(f"policy stage failed ({done.returncode}): {done.stderr[-2000:]}")
        wall = time.perf_counter() - start
    return {"seeds": seeds, "steps": steps, "wall_s": wall, "peak_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}


def main(seeds: int = 5, steps: int = 100, threads: int = 1, stage_steps: int = 200, device: str = "auto",
         out: Path = Path("reports/benchmarks/iql_throughput.json")) -> None:
    device = resolve_device(device)
    if threads:
        torch.set_num_threads(threads)
    lone = iql_rate(1, steps, device)
    batched = iql_rate(seeds, steps, device)
    matmul = matmul_gflops(device)
    model_gflops = batched * seeds * flops_per_seed_step() / 1e9
    result = {
        "device": device if device == "cpu" else torch.cuda.get_device_name(),
        "torch_threads": torch.get_num_threads(),
        "matmul_1024_gflops": matmul,
        "iql_gflops_batched": model_gflops,
        "iql_fraction_of_matmul": model_gflops / matmul,
        "batch_size": 256,
        "hidden": [256, 256],
        "steps_per_s_1_seed": lone,
        f"steps_per_s_{seeds}_seeds": batched,
        f"seed_steps_per_s_{seeds}_seeds": batched * seeds,
        "seed_steps_ratio": batched * seeds / lone,
        "peak_rss_mb_benchmark": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    if device == "cuda":
        result["peak_cuda_mb"] = torch.cuda.max_memory_allocated() / 2**20
    if stage_steps:
        result["policy_stage"] = stage_peak_memory(seeds, stage_steps)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    typer.run(main)
