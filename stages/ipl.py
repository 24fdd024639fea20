"""ipl@<run>: Inverse Preference Learning on the target dataset and one label set (no reward model)."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors, select_seeds


def ipl(
    labels: Path = typer.Option(..., "--labels", help="label store, e.g. data/labels/faucet-close-window-open-scripted.zarr"),
    target: Path = typer.Option(..., "--target", help="target store whose segments the labels index, e.g. data/target/window-open.zarr"),
    seeds: str = typer.Option(None, "--seeds", help="seeds trained together, e.g. 0,1 or 0-4 (default: params seed)"),
    num_seeds: int = typer.Option(None, "--num-seeds", min=1, max=64, help="instead of --seeds: seeds seed..seed+N-1 (params: seed)"),
    out: Path = typer.Option(..., "--out", help="output directory (policy.pt, train.json), as `pearl policy`; its name is the run's name"),
    curves: Path = typer.Option(None, "--curves", help="learning-curve TSV (default reports/curves/<run>.tsv; JSON beside)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Train IPL (IQL variant) for every seed at once with periodic evaluation (params: seed, device, ipl, eval)."""
    with friendly_errors():
        from pipeline.runners.ipl import IPLPaths, run

        cfg = config(params)
        seed_list = select_seeds(cfg.seed, seeds, num_seeds, [cfg.seed])
        typer.echo(run(cfg, IPLPaths(labels, target, out, curves or Path(f"reports/curves/{out.name}.tsv"), tuple(seed_list))))
