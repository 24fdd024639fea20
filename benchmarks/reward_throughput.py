"""Reward-model training throughput: S=1 vs S=5 seeds batched (vmap), pairs/s and peak memory.

Each configuration runs in its own fresh process (so its peak RSS is its own), on the quick
profile's architecture and random segments of the quick target's shape (H=50, obs 39, action 4).
Writes reports/benchmarks/reward_throughput.json; the ratio is measured in one invocation.

    .venv/bin/python benchmarks/reward_throughput.py [--steps 5] [--batch 64] [--embed 64]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import time
from pathlib import Path

OUT = Path("reports/benchmarks/reward_throughput.json")


def _measure(seeds: int, steps: int, batch: int, embed: int, threads: int, queue) -> None:
    import numpy as np
    import torch

    from pipeline.config import load_config, resolve_device
    from pipeline.reward.train import _Batches, pair_loss
    from pipeline.reward.train import PreferenceData, architecture
    from pipeline.reward.transformer import SeedEnsemble, build_model

    if threads:
        torch.set_num_threads(threads)
    device = resolve_device("auto")
    rng = np.random.default_rng(0)
    k, h = 500, 50
    data = PreferenceData(rng.normal(size=(k, h, 39)).astype(np.float32), rng.normal(size=(k, h, 4)).astype(np.float32),
                          np.zeros(k), rng.integers(0, k, 1000), rng.integers(0, k, 1000),
                          rng.integers(0, 2, 1000).astype(np.float32), np.zeros(1000, np.float32))
    cfg = load_config(Path("profiles/quick.yaml"))  # the quick profile, resized by the flags
    pt = cfg.pt.model_copy(update={"embed_dim": embed, "pref_attn_dim": embed, "batch_size": batch})
    ids = list(range(seeds))
    ens = SeedEnsemble([build_model(architecture("pt", pt, cfg.rpt, 39, 4, h), s) for s in ids], device)
    batches = _Batches(data, ids, device)
    opt = torch.optim.AdamW(list(ens.params.values()), lr=1e-4)
    pairs = torch.as_tensor(rng.integers(0, 1000, size=(seeds, batch)), device=device)

    def step() -> None:
        loss = pair_loss(ens, batches, pairs, "pt", {"pt": cfg.pt, "rpt": cfg.rpt, "pt_semi": cfg.pt_semi}, training=True)["loss"].sum()
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()  # warm-up
    if device == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    if device == "cuda":
        torch.cuda.synchronize()
    elapsed = time.perf_counter() - start
    queue.put({
        "seeds": seeds, "device": device, "steps": steps, "batch_pairs": batch, "embed_dim": embed,
        "seconds_per_step": elapsed / steps, "pairs_per_s": seeds * batch * steps / elapsed,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "peak_cuda_mib": torch.cuda.max_memory_allocated() / 2**20 if device == "cuda" else None,
    })


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--embed", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (0 = all)")
    args = parser.parse_args()
    ctx = mp.get_context("spawn")
    results = []
    for seeds in (1, 5):
        queue = ctx.Queue()
        proc = ctx.Process(target=_measure, args=(seeds, args.steps, args.batch, args.embed, args.threads, queue))
        proc.start()
        results.append(queue.get())
        proc.join()
    one, five = results
    report = {
        "runs": results,
        "seed_pairs_per_s_ratio_5_vs_1": five["pairs_per_s"] / one["pairs_per_s"],
        "step_time_ratio_5_vs_1": five["seconds_per_step"] / one["seconds_per_step"],
        "note": "pairs/s counts seed-pairs (S x batch); a ratio > 1 means batching seeds beats running them one by one",
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
