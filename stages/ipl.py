"""ipl@<run>: Inverse Preference Learning on the target dataset and one label set (no reward model)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from pipeline import not_applicable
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
        import numpy as np
        import torch

        from pipeline.artifacts import check_env_dims, check_labels_match_target, read_store
        from pipeline.config import resolve_device, to_params
        from pipeline.evaluate import evaluate_policies, make_pool, torch_policy, write_curve
        from pipeline.reward.train import preference_data
        from pipeline.atomic import write_timings
        from pipeline.rl.iql import checkpoint, offline_data, save_policy
        from pipeline.rl.ipl import BatchedIPL, PreferencePairs, train_ipl

        cfg = config(params)
        seed_list = select_seeds(cfg.seed, seeds, num_seeds, [cfg.seed])
        if cfg.ipl.threads:
            torch.set_num_threads(cfg.ipl.threads)
        device = resolve_device(cfg.device)
        store, label_store = read_store(target, "target"), read_store(labels, "labels")
        if (reason := not_applicable.label_set_reason(label_store)) is not None:  # a cell DVC's matrix cannot skip
            not_applicable.write_folder(out, out.name, reason)
            write_curve([], [], curves or Path(f"reports/curves/{out.name}.tsv"))
            typer.echo(f"wrote {out}: not applicable ({reason})")
            return
        check_labels_match_target(label_store, store)
        prefs = preference_data(label_store, store)
        pairs = PreferencePairs.from_arrays(prefs.seg_obs, prefs.seg_act, prefs.first, prefs.second, prefs.label, device)
        n_steps = len(store.arrays["actions"])
        data = offline_data(store.arrays, np.zeros((len(seed_list), n_steps), np.float32), device)  # IPL needs no rewards
        model = BatchedIPL(cfg.ipl, seed_list, store.attrs["obs_dim"], store.attrs["action_dim"], device)
        task, n = store.attrs["task"], len(seed_list)
        pool = make_pool(task, cfg.eval, n * cfg.eval.curve_episodes)
        check_env_dims(store, pool.envs[0])

        def evaluate(m: BatchedIPL):
            return evaluate_policies(torch_policy(m.act, device), n, cfg.eval.curve_episodes, pool, cfg.eval.env_seed).success_rate

        start = time.perf_counter()
        curve = train_ipl(model, data, pairs, cfg.ipl.steps, cfg.ipl.eval_interval, evaluate)
        elapsed = time.perf_counter() - start
        pool.close()

        meta = {"task": task, "target": str(target), "obs_dim": store.attrs["obs_dim"], "action_dim": store.attrs["action_dim"],
                "rewards": "ipl (implicit)", "labels": str(labels), "label_method": label_store.attrs.get("method"),
                "num_pairs": len(pairs), "params": {"seed": cfg.seed, "device": cfg.device, "ipl": to_params(cfg.ipl), "eval": to_params(cfg.eval)}}
        summary = {"run": out.name, "seeds": seed_list, "steps": cfg.ipl.steps,  # no clock, no host: a DVC out
                   "final_curve_success": curve[-1]["success"] if curve else None, **meta}
        save_policy(out, checkpoint(model, meta), summary)
        tsv, js = write_curve(curve, seed_list, curves or Path(f"reports/curves/{out.name}.tsv"))
        write_timings(out.name, "ipl", train_seconds=elapsed, device=device, seeds=n, steps=cfg.ipl.steps)
        typer.echo(f"wrote {out / 'policy.pt'}, {tsv}, {js}: {n} seeds x {cfg.ipl.steps} steps in {elapsed:.0f} s; "
                   f"last curve success {curve[-1]['success'] if curve else '-'}")
