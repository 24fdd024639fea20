"""evaluate@<run>: final evaluation of a trained policy (every seed) and an optional rollout video."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from pipeline import not_applicable
from pipeline.artifacts import ArtifactError
from pipeline.atomic import atomic_write_text, write_timings
from pipeline.config import Config, resolve_device, to_params


@dataclass(frozen=True)
class EvaluatePaths:
    policy: Path  # folder written by `pearl policy` / `pearl ipl`; its name is the run's name
    out: Path  # metrics JSON
    video: Path  # rollout video, written only if video.enabled


def run(cfg: Config, paths: EvaluatePaths) -> str:
    """Roll out every seed's deterministic policy for eval.episodes seeded episodes; write the
    metrics (a git-tracked metric), the video and the timings."""
    import torch

    from pipeline.evaluate import evaluate_policies, make_pool, torch_policy
    from pipeline.runners.policy_folder import POLICY_FILE, read_policy

    run_name = paths.policy.name
    if (reason := not_applicable.folder_reason(paths.policy)) is not None:  # a cell DVC's matrix cannot skip
        not_applicable.write_metrics(paths.out, run_name, reason)
        return f"wrote {paths.out}: not applicable ({reason})"
    ckpt_path = paths.policy / POLICY_FILE
    if not ckpt_path.is_file():
        raise ArtifactError(f"{ckpt_path}: no policy checkpoint; run `pearl policy --out {paths.policy}` first")
    if cfg.iql.threads:
        torch.set_num_threads(cfg.iql.threads)
    device = resolve_device(cfg.device)
    model, meta = read_policy(paths.policy, device)  # a truncated or foreign policy.pt: one line naming it
    n, episodes = model.num_seeds, cfg.eval.episodes
    act = torch_policy(model.act, device)
    start = time.perf_counter()
    pool = make_pool(meta["task"], cfg.eval, n * episodes)
    result = evaluate_policies(act, n, episodes, pool, cfg.eval.env_seed, progress=True)
    pool.close()
    timings = {"eval_seconds": time.perf_counter() - start, "device": device}
    # a git-tracked metric: only what the policy and the params determine (timings: reports/timings)
    metrics = {"run": run_name, "task": meta["task"], "rewards": meta["rewards"], "seeds": model.seeds, **result.summary(),
               "params": {"eval": to_params(cfg.eval), "video": to_params(cfg.video)}}
    if cfg.video.enabled:
        from pipeline.video import record_video

        start = time.perf_counter()
        metrics["video"] = record_video(act, n, meta["task"], cfg.eval.env_seed, cfg.eval.episode_length, cfg.video, paths.video)
        timings["video_seconds"] = time.perf_counter() - start
    atomic_write_text(paths.out, json.dumps(metrics, indent=2) + "\n")
    write_timings(run_name, "evaluate", **timings)
    return (f"wrote {paths.out}: success {metrics['success_mean']:.2f} +- {metrics['success_std']:.2f} over seeds {model.seeds} "
            f"({episodes} episodes each)")
