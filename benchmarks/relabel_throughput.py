"""Relabelling throughput, in one process: every window through the whole model (the method before
the last-token shortcut) against ``predict_rewards`` (episode-start windows whole, every later window
through the last block for its last token only), on the quick profile's shapes (episodes of 500
steps, H = 50, obs 39, action 4, profiles/quick.yaml's pt and rpt, 5 seeds batched). Checks that both give the same rewards
and writes reports/benchmarks/relabel_throughput.json with the speed-up as a ratio.

    .venv/bin/python benchmarks/relabel_throughput.py [--episodes 4] [--seeds 5] [--threads 1] [--head rpt]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.config import load_config
from pipeline.reward.relabel import _window_rewards, predict_rewards, window_starts
from pipeline.reward.train import architecture
from pipeline.reward.transformer import SeedEnsemble, build_model

OUT = Path("reports/benchmarks/relabel_throughput.json")


def every_window_whole(ens: SeedEnsemble, obs: np.ndarray, act: np.ndarray, episode: np.ndarray, batch: int) -> np.ndarray:
    """The reference: each unique window through the whole model, the step read at its offset."""
    starts, offsets, lasts = window_starts(episode, ens.arch.segment_length)
    unique, first, inverse = np.unique(starts, return_index=True, return_inverse=True)
    whole = _window_rewards(ens, torch.as_tensor(obs), torch.as_tensor(act), unique, lasts[first], batch, "cpu", False, False)
    return whole[:, inverse.reshape(-1), offsets]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--head", default="rpt", choices=["pt", "rpt"])
    parser.add_argument("--batch", type=int, default=256, help="windows per forward pass (pt.relabel_batch)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    n = 500 * args.episodes
    obs, act = rng.normal(size=(n, 39)).astype(np.float32), rng.normal(size=(n, 4)).astype(np.float32)
    episode = np.repeat(np.arange(args.episodes), 500)
    cfg = load_config(Path("profiles/quick.yaml"))  # the quick profile's architecture
    arch = architecture(args.head, cfg.pt, cfg.rpt, 39, 4, 50)
    ens = SeedEnsemble([build_model(arch, s).eval() for s in range(args.seeds)])
    timings, outputs = {}, {}
    for name, run in (("every_window_whole", lambda: every_window_whole(ens, obs, act, episode, args.batch)),
                      ("last_token_shortcut", lambda: predict_rewards(ens, obs, act, episode, args.batch, progress=False))):
        start = time.perf_counter()
        outputs[name] = run()
        timings[name] = time.perf_counter() - start
    max_diff = float(np.abs(outputs["every_window_whole"] - outputs["last_token_shortcut"]).max())
    report = {
        "transitions": n, "seeds": args.seeds, "head": args.head, "torch_threads": args.threads,
        "seconds": timings, "speedup": timings["every_window_whole"] / timings["last_token_shortcut"],
        "max_abs_reward_difference": max_diff,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))
    if max_diff > 1e-4:
        raise SystemExit(f"the shortcut changed the rewards by {max_diff}")


if __name__ == "__main__":
    main()
