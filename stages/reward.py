"""reward@<run>: train PT / RPT / PT+Semi for every seed of a run on one label set, relabel the target."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from pipeline.artifacts import ArtifactError, check_labels_match_target, read_store
from pipeline import not_applicable
from pipeline.atomic import atomic_write_text
from pipeline.config import heldout_pairs, resolve_device, to_params
from stages.common import PARAMS_OPTION, config, friendly_errors

MODELS = ("pt", "rpt", "pt_semi")


def reward(
    labels: Path = typer.Option(..., help="label store, e.g. data/labels/faucet-close-window-open-cpa.zarr"),
    target: Path = typer.Option(..., help="target store whose segments the labels index"),
    model: str = typer.Option("pt", help="pt | rpt | pt_semi"),
    seeds: int = typer.Option(3, min=1, max=64, help="seeds seed..seed+N-1, trained together as one batched model"),
    out: Path = typer.Option(..., help="output folder: seed<s>.pt checkpoints and rewards.zarr"),
    metrics: Path = typer.Option(None, help="metrics JSON (default reports/rewards/<out folder name>.json)"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Train the reward model of a run and relabel the target's offline dataset (params: seed, device,
    pt; rpt for --model rpt; semi for --model pt_semi)."""
    with friendly_errors():
        if model not in MODELS:
            raise typer.BadParameter(f"--model {model!r}: choose one of {list(MODELS)}")
        cfg = config(params)
        from pipeline.reward import run_reward  # heavy: torch

        label_store, target_store = read_store(labels, "labels"), read_store(target, "target")
        if (reason := not_applicable.label_set_reason(label_store)) is not None:  # a cell DVC's matrix cannot skip
            not_applicable.write_folder(out, out.name, reason)
            not_applicable.write_metrics(metrics or Path("reports/rewards") / f"{out.name}.json", out.name, reason)
            typer.echo(f"wrote {out}: not applicable ({reason})")
            return
        check_labels_match_target(label_store, target_store)
        pairs = len(label_store["label"])
        if pairs - heldout_pairs(pairs, cfg.pt.holdout_fraction) < 1:
            raise ArtifactError(f"{labels}: {pairs} labelled pairs leave none to train on after holding out "
                                f"pt.holdout_fraction = {cfg.pt.holdout_fraction} of them (at least one)")
        provenance = {"seed": cfg.seed, "device": cfg.device, "pt": to_params(cfg.pt)}
        if model == "rpt":
            provenance["rpt"] = cfg.rpt.model_dump(mode="json", by_alias=True)
        if model == "pt_semi":
            provenance["pt_semi"] = to_params(cfg.pt_semi)
        run = out.name
        result = run_reward(label_store, target_store, model, cfg.pt, cfg.rpt, cfg.pt_semi,
                            [cfg.seed + i for i in range(seeds)], out, resolve_device(cfg.device), provenance, run)
        metrics = metrics or Path("reports/rewards") / f"{run}.json"
        atomic_write_text(metrics, json.dumps(result, indent=2) + "\n")
        typer.echo(
            f"wrote {out} and {metrics}: held-out acc {result['heldout_accuracy']:.3f}, oracle acc (all pairs) "
            f"{result['oracle_accuracy_all_pairs']:.3f}, return pearson {result['return_pearson']:.3f}"
        )
