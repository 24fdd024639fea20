"""policy@<run>: IQL on the target dataset with one run's rewards, all seeds batched in one model."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors, select_seeds


def policy(
    target: Path = typer.Option(..., "--target", help="target store, e.g. data/target/window-open.zarr"),
    rewards: str = typer.Option(..., "--rewards", help="rewards store data/rewards/<run>/rewards.zarr | ground-truth | constant (label-free control)"),
    seeds: str = typer.Option(None, "--seeds", help="seeds trained together, e.g. 0,1,2,3,4 or 0-4 (default: the rewards store's seeds, else 0)"),
    num_seeds: int = typer.Option(None, "--num-seeds", min=1, max=64, help="instead of --seeds: seeds seed..seed+N-1 (params: seed)"),
    out: Path = typer.Option(..., "--out", help="output directory (policy.pt, train.json); its name is the run's name"),
    curves: Path = typer.Option(None, "--curves", help="learning-curve TSV for dvc plots (default reports/curves/<run>.tsv; JSON beside)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Train IQL for every seed at once with periodic evaluation (params: seed, device, iql, eval)."""
    with friendly_errors():
        from pipeline.runners.policy import PolicyPaths, run

        cfg = config(params)
        seed_list = select_seeds(cfg.seed, seeds, num_seeds, None)  # None: the rewards store's seeds
        typer.echo(run(cfg, PolicyPaths(target, rewards, out, curves or Path(f"reports/curves/{out.name}.tsv"),
                                        None if seed_list is None else tuple(seed_list))))
