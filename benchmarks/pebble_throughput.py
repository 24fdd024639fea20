"""PEBBLE throughput on this machine: env steps/s, SAC updates/s, and the SAC update's arithmetic
rate against raw matmul throughput measured in the same process with the same thread count.

    .venv/bin/python benchmarks/pebble_throughput.py [--threads 1] [--batch 512] [--updates 100] [--params params.yaml]

Writes reports/benchmarks/pebble_throughput.json. A SAC update (3x256 actor and twin critics) is
~2.3 GFLOP at batch 512, but it is ~20 small GEMMs plus ~100 elementwise/optimizer kernels, each
launched from Python, so it reaches only a fraction of the large-matmul rate; the ratios below say
how large that fraction is here.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from pipeline.config import SACConfig, load_config
from pipeline.envs.metaworld import MetaWorldEnv
from pipeline.rl.sac import SAC, Batch

OBS_DIM, ACTION_DIM = 39, 4


def mlp_macs(dims: list[int]) -> int:
    return sum(a * b for a, b in zip(dims[:-1], dims[1:]))


def sac_update_flops(batch: int, hidden: int, depth: int) -> float:
    """Dense-layer FLOPs of one SAC update (2 per multiply-add; backward = 2x forward for a net
    whose weights train, 1x for the critic in the actor loss, which only passes input gradients)."""
    actor = mlp_macs([OBS_DIM, *[hidden] * depth, 2 * ACTION_DIM])
    twin = 2 * mlp_macs([OBS_DIM + ACTION_DIM, *[hidden] * depth, 1])
    critic_step = actor + twin + twin + 2 * twin  # next action, target Q, Q forward, Q backward
    actor_step = actor + twin + twin + 2 * actor  # forward both, critic input grads, actor backward
    return 2.0 * batch * (critic_step + actor_step)


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def matmul_gflops(m: int, k: int, n: int, repeats: int) -> float:
    a, b = torch.randn(m, k), torch.randn(k, n)
    return 2.0 * m * k * n / timed(lambda: a @ b, repeats) / 1e9


def env_steps_per_s(steps: int) -> float:
    env = MetaWorldEnv("window-open", seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    for _ in range(steps):
        if env.step(rng.uniform(-1, 1, ACTION_DIM)).truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def sac_updates_per_s(sac: SACConfig, batch: int, updates: int) -> float:
    """The params' SAC (``sac``) at minibatch ``batch``, on random transitions."""
    torch.manual_seed(0)
    agent = SAC(OBS_DIM, ACTION_DIM, sac.model_copy(update={"batch_size": batch}))
    data = Batch(torch.randn(batch, OBS_DIM), torch.rand(batch, ACTION_DIM) * 2 - 1, torch.randn(batch, 1),
                 torch.randn(batch, OBS_DIM), torch.ones(batch, 1))
    return 1.0 / timed(lambda: agent.update(data), updates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the pebble default is 1)")
    parser.add_argument("--batch", type=int, default=512)
    parser.add_argument("--updates", type=int, default=100)
    parser.add_argument("--env-steps", type=int, default=3000)
    parser.add_argument("--params", type=Path, default=Path("params.yaml"), help="its `sac` section is the agent timed")
    parser.add_argument("--out", type=Path, default=Path("reports/benchmarks/pebble_throughput.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    env_rate = env_steps_per_s(args.env_steps)
    sac = load_config(args.params).sac
    update_rate = sac_updates_per_s(sac, args.batch, args.updates)
    flops = sac_update_flops(args.batch, sac.hidden_dim, sac.hidden_depth)
    width = sac.hidden_dim
    layer_gemm = matmul_gflops(args.batch, width, width, 500)  # one hidden layer of the update
    big_gemm = matmul_gflops(2048, 2048, 2048, 5)  # the machine's dense peak, roughly
    sac_gflops = flops * update_rate / 1e9
    # one PEBBLE step = one env step + one actor forward + one SAC update
    loop_bound = 1.0 / (1.0 / env_rate + 1.0 / update_rate)
    result = {
        "machine": {"cpu": platform.processor() or platform.machine(), "torch": torch.__version__,
                    "threads": args.threads, "cuda": torch.cuda.is_available()},
        "env_steps_per_s": round(env_rate, 1),
        "sac_updates_per_s": round(update_rate, 2),
        "sac_batch": args.batch,
        "sac_update_gflop": round(flops / 1e9, 3),
        "sac_achieved_gflops": round(sac_gflops, 2),
        f"matmul_gflops_{args.batch}x{width}x{width}": round(layer_gemm, 2),
        "matmul_gflops_2048cubed": round(big_gemm, 2),
        "sac_vs_layer_gemm": round(sac_gflops / layer_gemm, 3),
        "sac_vs_big_gemm": round(sac_gflops / big_gemm, 3),
        "pebble_steps_per_s_bound": round(loop_bound, 2),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
