"""policy@<run>: IQL on the target dataset with one run's rewards, all seeds batched in one model."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from pipeline import not_applicable
from stages.common import PARAMS_OPTION, config, friendly_errors, select_seeds


def default_seeds(rewards: str, base_seed: int) -> list[int]:
    """A run's policy seeds are its reward models' seeds: read them from the rewards store."""
    if rewards in ("ground-truth", "constant"):
        return [base_seed]
    from pipeline.artifacts import read_store

    return [int(s) for s in read_store(rewards, "rewards")["seeds"]]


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
        import torch

        from pipeline.artifacts import check_env_dims, read_store
        from pipeline.config import resolve_device, to_params
        from pipeline.evaluate import evaluate_policies, make_pool, torch_policy, write_curve
        from pipeline.atomic import write_timings
        from pipeline.rl.iql import BatchedIQL, checkpoint, offline_data, resolve_rewards, save_policy, train_iql

        cfg = config(params)
        if rewards not in ("ground-truth", "constant") and (reason := not_applicable.folder_reason(Path(rewards).parent)):
            not_applicable.write_folder(out, out.name, reason)
            write_curve([], [], curves or Path(f"reports/curves/{out.name}.tsv"))
            typer.echo(f"wrote {out}: not applicable ({reason})")
            return
        seed_list = select_seeds(cfg.seed, seeds, num_seeds, default_seeds(rewards, cfg.seed))
        if cfg.iql.threads:
            torch.set_num_threads(cfg.iql.threads)
        device = resolve_device(cfg.device)
        store = read_store(target, "target")
        reward_matrix, reward_meta = resolve_rewards(rewards, store.arrays, seed_list, cfg.iql)
        data = offline_data(store.arrays, reward_matrix, device)
        model = BatchedIQL(cfg.iql.for_task(store.attrs["task"]), seed_list, store.attrs["obs_dim"], store.attrs["action_dim"], device)
        task, n = store.attrs["task"], len(seed_list)
        pool = make_pool(task, cfg.eval, n * cfg.eval.curve_episodes)
        check_env_dims(store, pool.envs[0])

        def evaluate(m: BatchedIQL):
            return evaluate_policies(torch_policy(m.act, device), n, cfg.eval.curve_episodes, pool, cfg.eval.env_seed).success_rate

        start = time.perf_counter()
        curve = train_iql(model, data, cfg.iql.steps, cfg.iql.eval_interval, evaluate)
        elapsed = time.perf_counter() - start
        pool.close()

        meta = {"task": task, "target": str(target), "obs_dim": store.attrs["obs_dim"], "action_dim": store.attrs["action_dim"], **reward_meta,
                "params": {"seed": cfg.seed, "device": cfg.device, "iql": to_params(cfg.iql), "eval": to_params(cfg.eval)}}
        summary = {"run": out.name, "seeds": seed_list, "steps": cfg.iql.steps,  # no clock, no host: a DVC out
                   "final_curve_success": curve[-1]["success"] if curve else None, **meta}
        save_policy(out, checkpoint(model, meta), summary)
        tsv, js = write_curve(curve, seed_list, curves or Path(f"reports/curves/{out.name}.tsv"))
        write_timings(out.name, "policy", train_seconds=elapsed, device=device, seeds=n, steps=cfg.iql.steps)
        typer.echo(f"wrote {out / 'policy.pt'}, {tsv}, {js}: {n} seeds x {cfg.iql.steps} steps in {elapsed:.0f} s; "
                   f"last curve success {curve[-1]['success'] if curve else '-'}")
