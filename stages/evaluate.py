"""evaluate@<run>: final evaluation of a trained policy (every seed) and an optional rollout video."""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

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
        from pipeline.config import resolve_device, to_params
        from pipeline.evaluate import evaluate_policies, make_pool, torch_policy
        from pipeline.rl.iql import load_policy

        cfg, run = config(params), policy.name
        ckpt_path = policy / "policy.pt"
        if not ckpt_path.is_file():
            raise ArtifactError(f"{ckpt_path}: no policy checkpoint; run `pearl policy --out {policy}` first")
        if cfg.iql.threads:
            torch.set_num_threads(cfg.iql.threads)
        device = resolve_device(cfg.device)
        ckpt = torch.load(ckpt_path, map_location=device, weights_only=True)
        model, meta = load_policy(ckpt, device), ckpt["meta"]
        n, episodes = model.num_seeds, cfg.eval.episodes
        act = torch_policy(model.act, device)
        start = time.perf_counter()
        pool = make_pool(meta["task"], cfg.eval, n * episodes)
        result = evaluate_policies(act, n, episodes, pool, cfg.eval.env_seed, progress=True)
        pool.close()
        metrics = {"run": run, "task": meta["task"], "rewards": meta["rewards"], "seeds": model.seeds, **result.summary(),
                   "eval_seconds": time.perf_counter() - start, "params": {"eval": to_params(cfg.eval), "video": to_params(cfg.video)}}
        if cfg.video.enabled:
            from pipeline.video import record_video

            path = video or Path(f"reports/videos/{run}.{cfg.video.format}")
            metrics["video"] = record_video(act, n, meta["task"], cfg.eval.env_seed, cfg.eval.episode_length, cfg.video, path)
        out = out or Path(f"reports/eval/{run}.json")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(metrics, indent=2))
        typer.echo(f"wrote {out}: success {metrics['success_mean']:.2f} +- {metrics['success_std']:.2f} over seeds {model.seeds} "
                   f"({episodes} episodes each)")
