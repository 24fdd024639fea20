"""The IQL benchmark's FLOP count, which every GEMM-bound fraction divides by, against the products an
update actually dispatches: a forward computed twice, or one dropped, changes the recorded calls."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("iql_throughput", ROOT / "benchmarks" / "iql_throughput.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("seeds", [1, 3])
def test_counted_flops_equal_the_dispatched_gemms(bench, seeds):
    cfg = bench.benchmark_config(ROOT / "params.yaml").model_copy(update={"hidden": [32, 16], "batch_size": 8})
    recorder = bench.GemmRecorder().record(bench.Variant(cfg, seeds, compiled=False, device="cpu"))
    assert recorder.calls, "no GEMM recorded"
    assert recorder.flops() == seeds * bench.flops_per_seed_step(cfg)
    assert recorder.replay_seconds(2, "cpu") > 0
