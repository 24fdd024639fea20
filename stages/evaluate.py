"""evaluate@<run>: final evaluation of a trained policy (every seed) and an optional rollout video."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

from pipeline import not_applicable
from stages.common import PARAMS_OPTION, config, friendly_errors


def evaluate(
    policy: Path = typer.Option(..., "--policy", help="directory written by `pearl policy` (holds policy.pt)"),
    out: Path = typer.Option(None, "--out", help="metrics JSON (default reports/eval/<run>.json)"),
    video: Path = typer.Option(None, "--video", help="rollout video (default reports/videos/<run>.<video.format>); only if video.enabled"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Roll out every seed's deterministic policy for eval.episodes seeded episodes (params: device, eval, video)."""
    with friendly_errors():
        import torch

        from pipeline.artifacts import ArtifactError
        from pipeline.atomic import atomic_write_text, write_timings
        from pipeline.config import resolve_device, to_params
        from pipeline.evaluate import evaluate_policies, make_pool, torch_policy
        from pipeline.rl.iql import read_policy

        cfg, run = config(params), policy.name
        if (reason := not_applicable.folder_reason(policy)) is not None:  # a cell DVC's matrix cannot skip
            not_applicable.write_metrics(out or Path(f"reports/eval/{run}.json"), run, reason)
            typer.echo(f"wrote {out or Path(f'reports/eval/{run}.json')}: not applicable ({reason})")
            return
        ckpt_path = policy / "policy.pt"
        if not ckpt_path.is_file():
            raise ArtifactError(f"{ckpt_path}: no policy checkpoint; run `pearl policy --out {policy}` first")
        if cfg.iql.threads:
            torch.set_num_threads(cfg.iql.threads)
        device = resolve_device(cfg.device)
        model, meta = read_policy(policy, device)  # a truncated or foreign policy.pt: one line naming it
        n, episodes = model.num_seeds, cfg.eval.episodes
        act = torch_policy(model.act, device)
        start = time.perf_counter()
        pool = make_pool(meta["task"], cfg.eval, n * episodes)
        result = evaluate_policies(act, n, episodes, pool, cfg.eval.env_seed, progress=True)
        pool.close()
        timings = {"eval_seconds": time.perf_counter() - start, "device": device}
        # a git-tracked metric: only what the policy and the params determine (timings: reports/timings)
        metrics = {"run": run, "task": meta["task"], "rewards": meta["rewards"], "seeds": model.seeds, **result.summary(),
                   "params": {"eval": to_params(cfg.eval), "video": to_params(cfg.video)}}
        if cfg.video.enabled:
            from pipeline.video import record_video

            path = video or Path(f"reports/videos/{run}.{cfg.video.format}")
            start = time.perf_counter()
            metrics["video"] = record_video(act, n, meta["task"], cfg.eval.env_seed, cfg.eval.episode_length, cfg.video, path)
            timings["video_seconds"] = time.perf_counter() - start
        out = out or Path(f"reports/eval/{run}.json")
        atomic_write_text(out, json.dumps(metrics, indent=2) + "\n")
        write_timings(run, "evaluate", **timings)
        typer.echo(f"wrote {out}: success {metrics['success_mean']:.2f} +- {metrics['success_std']:.2f} over seeds {model.seeds} "
                   f"({episodes} episodes each)")
