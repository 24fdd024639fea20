"""policy@<run>: IQL on the target dataset with one run's rewards, all seeds batched in one model
(several runs on one target store with repeated --rewards/--out, trained as one model)."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors, select_seeds


def policy(
    target: Path = typer.Option(..., "--target", help="target store, e.g. data/target/window-open.zarr"),
    rewards: list[str] = typer.Option(..., "--rewards", help="rewards store data/rewards/<run>/rewards.zarr | ground-truth | constant (label-free control); repeat it, with --out, to train several runs as one model"),
    seeds: str = typer.Option(None, "--seeds", help="seeds trained together, e.g. 0,1,2,3,4 or 0-4 (default: the rewards store's seeds, else 0); every run's"),
    num_seeds: int = typer.Option(None, "--num-seeds", min=1, max=64, help="instead of --seeds: seeds seed..seed+N-1 (params: seed)"),
    out: list[Path] = typer.Option(..., "--out", help="output directory (policy.pt, train.json); its name is the run's name; one per --rewards"),
    curves: list[Path] = typer.Option(None, "--curves", help="learning-curve TSV for dvc plots (default reports/curves/<run>.tsv; JSON beside); none or one per --rewards"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Train IQL for every seed at once with periodic evaluation (params: seed, device, iql, eval)."""
    with friendly_errors():
        from pipeline.runners.policy import PolicyPaths, check_batchable, run_batched

        if len(out) != len(rewards) or (curves and len(curves) != len(rewards)):
            raise typer.BadParameter(f"{len(rewards)} --rewards need as many --out ({len(out)} given) and no --curves "
                                     f"or as many ({len(curves or [])} given)")
        cfg = config(params)
        seed_list = select_seeds(cfg.seed, seeds, num_seeds, None)  # None: the rewards store's seeds
        curve_paths = curves or [Path(f"reports/curves/{o.name}.tsv") for o in out]
        runs = [PolicyPaths(target, r, o, c, None if seed_list is None else tuple(seed_list))
                for r, o, c in zip(rewards, out, curve_paths)]
        try:
            check_batchable(runs)
        except ValueError as err:
            raise typer.BadParameter(str(err)) from None
        typer.echo(run_batched(cfg, runs))
