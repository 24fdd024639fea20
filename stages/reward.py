"""reward@<run>: train PT / RPT / PT+Semi for every seed of a run on one label set, relabel the target."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors, select_seeds

def reward(
    labels: Path = typer.Option(..., help="label store, e.g. data/labels/faucet-close-window-open-cpa.zarr"),
    target: Path = typer.Option(..., help="target store whose segments the labels index"),
    model: str = typer.Option("pt", help="a reward model of pipeline/reward/registry.py: pt | rpt | pt_semi"),
    seeds: str = typer.Option(None, "--seeds", help="seeds trained together as one batched model, e.g. 0,1,2 or 0-4 (default: 3 seeds, seed..seed+2)"),
    num_seeds: int = typer.Option(None, "--num-seeds", min=1, max=64, help="instead of --seeds: seeds seed..seed+N-1 (params: seed)"),
    out: Path = typer.Option(..., help="output folder: seed<s>.pt checkpoints and rewards.zarr"),
    metrics: Path = typer.Option(None, help="metrics JSON (default reports/rewards/<out folder name>.json)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Train the reward model of a run and relabel the target's offline dataset (params: seed, device,
    pt; rpt for --model rpt; pt_semi for --model pt_semi)."""
    with friendly_errors():
        from pipeline.reward.registry import names as reward_models  # the registry imports no torch

        if model not in reward_models():
            raise typer.BadParameter(f"--model {model!r}: choose one of {list(reward_models())}")
        cfg = config(params)
        from pipeline.runners.reward import RewardPaths, run  # heavy: torch

        seed_list = select_seeds(cfg.seed, seeds, num_seeds, [cfg.seed + i for i in range(3)])
        typer.echo(run(cfg, RewardPaths(labels, target, model, tuple(seed_list), out,
                                        metrics or Path("reports/rewards") / f"{out.name}.json")))
