"""IQL update throughput against this machine's GEMM rate, all in one process: seed-steps/s eager vs
compiled (``iql.compile``) and 1 vs S batched seeds, in float32; the FLOPs of one seed-step counted from
the layer shapes; the rate of the (batch x hidden) @ (hidden x hidden) GEMM, 256x256 at the params'
sizes; and the fraction of that bound each variant reaches. Beside it, the same GEMM as one ``bmm``
over 2 x S members' own operands (the twin critics' shape in the step), whose operands no longer stay
in cache between calls as the lone pair's do, and the S-seed step's fraction of that rate. And the step's
own GEMM calls (recorded from the eager S-seed step: transposed operands, K = batch weight gradients;
operands that shared memory there share it in the replay) replayed alone, in the same rounds: their
rate against the bound, and their time as a share of the compiled step's (near 1: the step is its
GEMMs, and only faster products would raise its fraction; the compiled step may lay operands out
otherwise than eager, so the share can pass 1). Then the compiled S-seed step with
bfloat16 products (``iql.matmul_dtype: bfloat16``) against the same float32 bound and against the
bfloat16 GEMM's rate, measured in the same rounds, where the device runs bfloat16 natively (elsewhere
only the emulated GEMM's rate is recorded, and ``bfloat16_native`` is false). And ``--runs`` runs of S
seeds trained as one model (`pearl policy` with repeated --rewards/--out, in the dtype that
``iql.matmul_dtype: auto`` picks) against one run of S seeds: the gain per seed-step from batching
runs. Writes reports/benchmarks/iql_throughput.json.

Usage: python benchmarks/iql_throughput.py [--seeds 5] [--runs 2] [--steps 30] [--rounds 5] [--threads 1]
                                           [--profile/--no-profile] [--stage-steps 0] [--retain/--default-malloc]

Like the policy stage, it first keeps freed memory for reuse (pipeline/malloc.py; ``--default-malloc``
times glibc's default instead, which page-faults every step's activations in again:
benchmarks/malloc_retain.py measures the difference).

On a shared machine absolute rates move with the load, so each of ``rounds`` rounds times the GEMM
and every variant back to back, and each figure is the median over rounds (a fraction is taken
within its round); compare ratios, not rates, across runs. The timed loop is ``train_iql`` itself
(minibatch draws and gathers included). ``--profile`` adds a torch.profiler breakdown of the compiled
S-seed step: the share of its time in GEMM calls, their own rate, and the largest other items.
``--stage-steps N`` also runs `pearl policy` for N steps in a child process for its peak memory
(needs data/target/window-open.zarr).
"""

from __future__ import annotations

import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import torch
import typer
import yaml

from pipeline.config import IQLConfig, load_config, resolve_device
from pipeline.malloc import retain_freed_memory
from pipeline.rl.iql import BatchedIQL, OfflineData, train_iql
from pipeline.rl.nets import resolve_matmul_dtype

TARGET = Path("data/target/window-open.zarr")
OBS_DIM, ACTION_DIM, DATASET_SIZE = 39, 4, 12_500  # Meta-World's shapes, the quick target store's size
GEMM_NAMES = ("aten::mm", "aten::bmm", "aten::addmm", "aten::baddbmm")


def benchmark_config(params: Path | str) -> IQLConfig:
    """The params' IQL section, with steps so many that the actor's rate schedule never reaches 0."""
    return load_config(params).iql.model_copy(update={"steps": 10**6})


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def gemm_gflops(m: int, k: int, n: int, device: str, seconds: float = 0.25, dtype: torch.dtype = torch.float32,
                members: int = 1) -> float:
    """``(m x k) @ (k x n)`` into a preallocated output, repeated for about ``seconds``. With
    ``members`` > 1, one ``bmm`` over that many distinct operand pairs, as the batched step's GEMMs
    meet them: its operands no longer all stay in a core's cache between calls, as the lone pair's do."""
    shape = (members,) if members > 1 else ()
    a, b = torch.randn(*shape, m, k, device=device, dtype=dtype), torch.randn(*shape, k, n, device=device, dtype=dtype)
    out = torch.empty(*shape, m, n, device=device, dtype=dtype)
    product = torch.bmm if members > 1 else torch.mm
    product(a, b, out=out)
    _sync(device)
    reps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(20):
            product(a, b, out=out)
        reps += 20
        _sync(device)
    return 2 * members * m * k * n * reps / (time.perf_counter() - start) / 1e9


def mlp_flops(dims: list[int]) -> int:
    """Forward FLOPs per sample of an MLP (2 per multiply-add)."""
    return 2 * sum(a * b for a, b in zip(dims[:-1], dims[1:]))


def trained_mlp_flops(dims: list[int]) -> int:
    """Forward + backward FLOPs per sample of an MLP trained on its parameters: every layer's weight
    gradient and every layer's input gradient but the first's (its input is data, needing none)."""
    return 3 * mlp_flops(dims) - 2 * dims[0] * dims[1]


def flops_per_seed_step(cfg: IQLConfig, obs: int = OBS_DIM, act: int = ACTION_DIM) -> int:
    """Dense-layer FLOPs of one seed's update, counted from the layer shapes: forward + backward of the
    actor, the twin critics and the value, plus the forwards without gradient: the twin target
    critics, and the updated value on s and s'."""
    hidden = list(cfg.hidden)
    actor, critic, value = [obs, *hidden, act], [obs + act, *hidden, 1], [obs, *hidden, 1]
    trained = trained_mlp_flops(actor) + 2 * trained_mlp_flops(critic) + trained_mlp_flops(value)
    return cfg.batch_size * (trained + 2 * mlp_flops(critic) + 2 * mlp_flops(value))


def synthetic_data(seeds: int, n: int, device: str) -> OfflineData:
    """Throughput does not depend on the values: random transitions of Meta-World's shapes."""
    g = torch.Generator().manual_seed(0)
    rand = lambda *shape: torch.rand(*shape, generator=g).to(device)  # noqa: E731
    return OfflineData(rand(n, OBS_DIM), rand(n, ACTION_DIM) * 2 - 1, rand(n, OBS_DIM), torch.ones(n, device=device), rand(seeds, n))


class Variant:
    """One batched model (``seeds`` seeds, eager or compiled) and its data; ``time(steps)`` in seconds.
    ``first_step_s``: its first step, which compiles (cold: inductor's on-disk caches are bypassed)."""

    def __init__(self, cfg: IQLConfig, seeds: int, compiled: bool, device: str, matmul_dtype: str = "float32"):
        from torch._inductor import config as inductor_config

        self.cfg = cfg.model_copy(update={"compile": compiled, "matmul_dtype": matmul_dtype})
        self.seeds, self.device = seeds, device
        self.model = BatchedIQL(self.cfg, list(range(seeds)), OBS_DIM, ACTION_DIM, device)
        self.data = synthetic_data(seeds, DATASET_SIZE, device)
        with inductor_config.patch({"force_disable_caches": True}):
            self.first_step_s = self.time(1)
        self.time(3)  # warm-up (CUDA graphs record on their first replays)

    def time(self, steps: int) -> float:
        _sync(self.device)
        start = time.perf_counter()
        train_iql(self.model, self.data, steps, progress=False)
        _sync(self.device)
        return time.perf_counter() - start


def is_gemm(event_name: str) -> bool:
    """A GEMM call: the aten op, or the shim a compiled step with a C++ wrapper calls it through."""
    return event_name in GEMM_NAMES or (event_name.startswith("aoti_torch_") and event_name.endswith("mm_out"))


def profile_step(cfg: IQLConfig, seeds: int, steps: int, flops: int, device: str) -> dict:
    """Where the compiled step's time goes: the share in GEMM calls and their rate (on the counted
    FLOPs), and the largest other items (inductor's kernels by name), per step. Its own model: the
    kernels record themselves only when compiled so."""
    from torch._inductor import config as inductor_config
    from torch.profiler import ProfilerActivity, profile

    torch._dynamo.reset()  # else the new model reuses the step compiled for the timed ones
    with inductor_config.patch({"cpp.enable_kernel_profile": True}):
        variant = Variant(cfg, seeds, True, device)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        wall = variant.time(steps)
    gemm_s, others = 0.0, {}
    for event in prof.key_averages():
        if is_gemm(event.key):
            gemm_s += event.self_cpu_time_total / 1e6
        else:
            others[event.key] = others.get(event.key, 0.0) + event.self_cpu_time_total / 1e6
    top = sorted(others.items(), key=lambda kv: -kv[1])[:8]
    return {
        "steps": steps, "step_ms": 1e3 * wall / steps,
        "gemm_share_of_step": gemm_s / wall,
        "gemm_calls_gflops_counted": steps * seeds * flops / gemm_s / 1e9,
        "largest_other_items_ms_per_step": {name[-90:]: round(1e3 * sec / steps, 3) for name, sec in top},
    }


class Operand(NamedTuple):
    """A recorded GEMM operand: where it lived (its storage's address) and its layout."""

    address: int
    shape: tuple[int, ...]
    stride: tuple[int, ...]
    offset: int
    dtype: torch.dtype


class GemmRecorder:
    """Records the GEMM calls an eager step dispatches, so that ``replay_seconds`` can time exactly
    those products alone: the step's own GEMM work (transposed operands, K = batch weight gradients
    included) with nothing else around it. Operands that shared memory in the step (a weight read by
    the forward and the backward, an activation by two products, a buffer the allocator handed out
    again) share it in the replay, so its cache reuse is the step's."""

    OPS = ("aten::mm", "aten::bmm", "aten::addmm", "aten::baddbmm")

    def __init__(self):
        self.calls: list[tuple] = []

    def record(self, variant: "Variant") -> "GemmRecorder":
        from torch.utils._python_dispatch import TorchDispatchMode

        calls = self.calls

        def operand(a):
            if not isinstance(a, torch.Tensor):
                return a
            return Operand(a.untyped_storage().data_ptr(), tuple(a.shape), tuple(a.stride()), a.storage_offset(), a.dtype)

        class Mode(TorchDispatchMode):
            def __torch_dispatch__(self, func, types, args=(), kwargs=None):
                if func._schema.name in GemmRecorder.OPS:
                    calls.append((func, [operand(a) for a in args], kwargs or {}))
                return func(*args, **(kwargs or {}))

        with Mode():
            variant.time(1)
        return self

    def flops(self) -> int:
        """2 x the multiply-adds of the recorded products (the last two operands' dims)."""
        total = 0
        for _, args, _ in self.calls:
            a, b = [x for x in args if isinstance(x, Operand)][-2:]
            batch = a.shape[0] if len(a.shape) == 3 else 1
            total += 2 * batch * a.shape[-2] * a.shape[-1] * b.shape[-1]
        return total

    def replay_seconds(self, steps: int, device: str) -> float:
        """The recorded calls, ``steps`` times over, on random operands laid out as recorded."""
        extent: dict[int, int] = {}  # storage address -> elements it must hold
        dtypes: dict[int, torch.dtype] = {}
        for x in (x for _, args, _ in self.calls for x in args if isinstance(x, Operand)):
            end = x.offset + 1 + sum((n - 1) * st for n, st in zip(x.shape, x.stride))
            extent[x.address], dtypes[x.address] = max(end, extent.get(x.address, 0)), x.dtype
        memory = {addr: torch.randn(n, device=device).to(dtypes[addr]) for addr, n in extent.items()}
        view = lambda x: memory[x.address].as_strided(x.shape, x.stride, x.offset) if isinstance(x, Operand) else x  # noqa: E731
        prepared = [(func, [view(x) for x in args], kwargs) for func, args, kwargs in self.calls]
        for func, args, kwargs in prepared:
            func(*args, **kwargs)
        _sync(device)
        start = time.perf_counter()
        for _ in range(steps):
            for func, args, kwargs in prepared:
                func(*args, **kwargs)
        _sync(device)
        return time.perf_counter() - start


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


def main(seeds: int = 5, runs: int = 2, steps: int = 30, rounds: int = 5, threads: int = 1, profile: bool = True, stage_steps: int = 0,
         device: str = "auto", params: Path = Path("params.yaml"), out: Path = Path("reports/benchmarks/iql_throughput.json"),
         retain: bool = typer.Option(True, "--retain/--default-malloc", help="the policy stage's allocator setting (pipeline/malloc.py)")) -> None:
    device = resolve_device(device)
    retained = retain and retain_freed_memory()
    if threads:
        torch.set_num_threads(threads)
    cfg = benchmark_config(params)
    flops = flops_per_seed_step(cfg)
    gemm_shape = (cfg.batch_size, cfg.hidden[0], cfg.hidden[0])
    many = f"{seeds}_seeds"
    variants = {f"{kind}_{n}_seed{'s' if n > 1 else ''}": Variant(cfg, n, kind == "compiled", device)
                for n in (1, seeds) for kind in ("eager", "compiled")}
    # emulated bfloat16 (no AVX512-BF16 or AMX) runs ~20x slower and says nothing: timed only where native,
    # and the run batching then in the float32 that iql.matmul_dtype: auto runs there
    fast = resolve_matmul_dtype("auto", device)
    native = fast == "bfloat16"
    bf16 = f"compiled_{many}_bfloat16"
    if native:
        variants[bf16] = Variant(cfg, seeds, True, device, "bfloat16")
    batched_runs = f"compiled_{runs}_runs_x_{many}_{fast}"  # runs x seeds members in one model
    if runs > 1:
        variants[batched_runs] = Variant(cfg, runs * seeds, True, device, fast)
    step_gemms = GemmRecorder().record(variants[f"eager_{many}"])  # the S-seed step's products, float32
    gemm, gemm_bf16, gemm_members, rates, fractions = [], [], [], {k: [] for k in variants}, {k: [] for k in variants}
    fraction_bf16, fraction_members, replay_s, replay_of_bound, fraction_replay = [], [], [], [], []
    for _ in range(rounds):  # the GEMMs and every variant back to back, so that a fraction shares its round's load
        gemm.append(gemm_gflops(*gemm_shape, device))
        gemm_bf16.append(gemm_gflops(*gemm_shape, device, dtype=torch.bfloat16))
        gemm_members.append(gemm_gflops(*gemm_shape, device, members=2 * seeds))  # the twin critics' bmm
        for name, v in variants.items():
            rates[name].append(v.seeds * steps / v.time(steps))
            fractions[name].append(rates[name][-1] * flops / 1e9 / gemm[-1])
        if native:
            fraction_bf16.append(rates[bf16][-1] * flops / 1e9 / gemm_bf16[-1])
        fraction_members.append(rates[f"compiled_{many}"][-1] * flops / 1e9 / gemm_members[-1])
        replay_s.append(step_gemms.replay_seconds(steps, device) / steps)
        replay_of_bound.append(step_gemms.flops() / replay_s[-1] / 1e9 / gemm[-1])
        fraction_replay.append(replay_s[-1] * rates[f"compiled_{many}"][-1] / seeds)  # GEMM time / step time
    same_dtype = bf16 if native else f"compiled_{many}"  # the run batching's baseline: one run, same dtype
    median = lambda xs: statistics.median(xs)  # noqa: E731
    seed_steps = {k: median(v) for k, v in rates.items()}
    fraction = {k: median(v) for k, v in fractions.items()}
    result = {
        "device": device if device == "cpu" else torch.cuda.get_device_name(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "retain_freed_memory": retained,
        "rounds": rounds, "steps_per_round": steps,
        "batch_size": cfg.batch_size, "hidden": list(cfg.hidden),
        "flops_per_seed_step": flops,
        "gemm_shape": list(gemm_shape),
        "gemm_gflops": median(gemm),
        "bound_seed_steps_per_s": median(gemm) * 1e9 / flops,
        "seed_steps_per_s": seed_steps,
        "gemm_fraction": fraction,
        "gemm_fraction_1_seed": fraction["compiled_1_seed"],
        f"gemm_fraction_{many}": fraction[f"compiled_{many}"],
        "compile_speedup_1_seed": median([c / e for c, e in zip(rates["compiled_1_seed"], rates["eager_1_seed"])]),
        f"compile_speedup_{many}": median([c / e for c, e in zip(rates[f"compiled_{many}"], rates[f"eager_{many}"])]),
        # the bound above is one operand pair hot in cache; this second reference times the step's own
        # GEMM shape, 2 x seeds members' matrices (the twin critics) in one bmm
        f"gemm_gflops_bmm_{2 * seeds}_members": median(gemm_members),
        f"gemm_fraction_{many}_of_bmm_{2 * seeds}_members": median(fraction_members),
        # the step's own GEMM calls (recorded from the eager S-seed step) replayed alone: about the most the
        # step could reach with all its other work gone (compiled layouts can beat eager's); their time
        # as a share of the compiled step's
        f"step_gemms_{many}": {"calls": len(step_gemms.calls), "flops_over_counted": step_gemms.flops() / (seeds * flops),
                               "gflops": step_gemms.flops() / median(replay_s) / 1e9,
                               "of_gemm_bound": median(replay_of_bound),
                               "share_of_compiled_step": median(fraction_replay)},
        f"batching_speedup_compiled_{many}": median([b / a for a, b in zip(rates["compiled_1_seed"], rates[f"compiled_{many}"])]),
        # bfloat16 products: the float32 fraction above (gemm_fraction[bf16]) can pass 1; this one is
        # against the bfloat16 GEMM's own rate, the bound that step can reach
        "bfloat16_native": native,
        "gemm_gflops_bfloat16": median(gemm_bf16),
        **({f"gemm_fraction_{many}_bfloat16_of_bfloat16_gemm": median(fraction_bf16),
            f"bfloat16_speedup_compiled_{many}": median([b / a for a, b in zip(rates[f"compiled_{many}"], rates[bf16])])}
           if native else {}),
        # per seed-step: > 1 where runs batched into one model beat one run's model (a GPU's idle width)
        **({f"run_batching_speedup_{runs}_runs_x_{many}_{fast}": median([b / a for a, b in zip(rates[same_dtype], rates[batched_runs])])}
           if runs > 1 else {}),
        "first_step_s": {k: v.first_step_s for k, v in variants.items()},  # the compiled ones compile there
    }
    if profile and device == "cpu":
        result[f"profile_compiled_{many}"] = profile_step(cfg, seeds, steps, flops, device)
    result["peak_rss_mb_benchmark"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if device == "cuda":
        result["peak_cuda_mb"] = torch.cuda.max_memory_allocated() / 2**20
    if stage_steps:
        result["policy_stage"] = stage_peak_memory(seeds, stage_steps)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    typer.run(main)
