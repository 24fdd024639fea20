"""evaluate@<run>: final evaluation of a trained policy (every seed) and an optional rollout video."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors


def evaluate(
    policy: Path = typer.Option(..., "--policy", help="directory written by `pearl policy` (holds policy.pt)"),
    out: Path = typer.Option(None, "--out", help="metrics JSON (default reports/eval/<run>.json)"),
    video: Path = typer.Option(None, "--video", help="rollout video (default reports/videos/<run>.<video.format>); only if video.enabled"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Roll out every seed's deterministic policy for eval.episodes seeded episodes (params: device, eval, video, iql.threads)."""
    with friendly_errors():
        from pipeline.runners.evaluate import EvaluatePaths, run

        cfg, run_name = config(params), policy.name
        typer.echo(run(cfg, EvaluatePaths(policy, out or Path(f"reports/eval/{run_name}.json"),
                                          video or Path(f"reports/videos/{run_name}.{cfg.video.format}"))))
