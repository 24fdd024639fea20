"""What ``pipeline.malloc.retain_freed_memory`` (the training stages' allocator setting) gains on the
training steps: the compiled S-seed IQL update (``train_iql``, the params' shapes, as
benchmarks/iql_throughput.py times it) and PEBBLE's SAC update (benchmarks/pebble_throughput.py).

The setting is process-wide and cannot be undone, so every round starts two fresh 1-thread child
processes one after the other, one with glibc's default allocator and one with the setting, and each
times the same steps after a warm-up; a speedup is the ratio within its round, the median over rounds.
IQL's trained tensors are hashed in both: the setting must not change a bit of them.
Writes reports/benchmarks/malloc_retain.json.

Usage: python benchmarks/malloc_retain.py [--seeds 5] [--steps 100] [--sac-updates 100] [--rounds 3]
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import queue
import statistics
from pathlib import Path

import typer

OUT = Path("reports/benchmarks/malloc_retain.json")


def _digest(tensors) -> str:
    h = hashlib.sha256()
    for t in tensors:
        h.update(t.detach().cpu().numpy().tobytes())
    return h.hexdigest()[:16]


def _iql(retain: bool, seeds: int, steps: int, params: str, results) -> None:
    import torch

    from iql_throughput import Variant, benchmark_config  # benchmarks/ is sys.path[0], in spawned children too
    from pipeline.malloc import retain_freed_memory

    torch.set_num_threads(1)
    if retain:
        retain_freed_memory()
    variant = Variant(benchmark_config(params), seeds, compiled=True, device="cpu")
    seconds = variant.time(steps)
    results.put((seeds * steps / seconds, _digest(t for _, t in sorted(variant.model.state_dict().items()))))


def _sac(retain: bool, updates: int, params: str, results) -> None:
    import torch

    from pebble_throughput import sac_updates_per_s
    from pipeline.config import load_config
    from pipeline.malloc import retain_freed_memory

    torch.set_num_threads(1)
    if retain:
        retain_freed_memory()
    results.put((sac_updates_per_s(load_config(params).sac, 512, updates), None))  # its agent is not returned: no digest


def _child(target, *args) -> tuple[float, str | None]:
    """Run ``target`` in a fresh spawned process; its (rate, digest). A child that dies fails the run."""
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    proc = ctx.Process(target=target, args=(*args, results))
    proc.start()
    while True:
        try:
            out = results.get(timeout=5)
            break
        except queue.Empty:
            if proc.exitcode is not None:
                raise RuntimeError(f"a benchmark process failed (exit code {proc.exitcode})") from None
    proc.join()
    return out


def compare(target, rounds: int, *args) -> dict:
    """Rate with glibc's default allocator and with the setting, round by round."""
    default, retained, digests = [], [], set()
    for _ in range(rounds):
        (rate_default, digest_default), (rate_retained, digest_retained) = (_child(target, r, *args) for r in (False, True))
        default.append(rate_default)
        retained.append(rate_retained)
        digests |= {digest_default, digest_retained}
    same = None if digests == {None} else len(digests) == 1  # every round and both settings: one digest
    return {"default_malloc": default, "retain_freed_memory": retained, "identical_tensors": same,
            "speedup": statistics.median(b / a for a, b in zip(default, retained))}


def main(seeds: int = 5, steps: int = 100, sac_updates: int = 100, rounds: int = 3, params: str = "params.yaml",
         out: Path = OUT) -> None:
    result = {
        "rounds": rounds, "threads": 1, "cpu_count": mp.cpu_count(),
        f"iql_compiled_{seeds}_seeds_seed_steps_per_s": {"steps": steps, **compare(_iql, rounds, seeds, steps, params)},
        "sac_updates_per_s_batch_512": {"updates": sac_updates, **compare(_sac, rounds, sac_updates, params)},
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    typer.run(main)
