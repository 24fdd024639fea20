"""A trained policy's folder (``policy.pt``, ``train.json``), shared by the policy, ipl and evaluate
runners, and the training run they share: periodic evaluation, checkpoint, learning curve, timings."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

from pipeline import not_applicable
from pipeline.artifacts import ArtifactError, Store, check_env_dims, read_checkpoint
from pipeline.atomic import atomic_dir, atomic_torch_save, atomic_write_text, write_timings
from pipeline.config import Config, IQLConfig
from pipeline.evaluate import evaluate_policies, make_pool, torch_policy, write_curve
from pipeline.rl.iql import BatchedIQL

POLICY_FILE, SUMMARY_FILE = "policy.pt", "train.json"


def checkpoint(model: BatchedIQL, meta: dict) -> dict:
    """Everything needed to rebuild the policy: weights, config, seeds, dimensions, provenance."""
    return {"state": {k: v.cpu() for k, v in model.state_dict().items()}, "cfg": model.cfg.model_dump(mode="json"), "seeds": model.seeds, "meta": meta}


def load_policy(ckpt: dict, device: str = "cpu") -> BatchedIQL:
    # inference is eager; the reward keys only shaped training (older checkpoints lack them)
    older = {"reward_models": "per_seed", "reward_cap_quantile": None, "matmul_dtype": "float32"}
    cfg = IQLConfig.model_validate({**older, **_tuples(ckpt["cfg"]), "compile": False})
    model = BatchedIQL(cfg, ckpt["seeds"], ckpt["meta"]["obs_dim"], ckpt["meta"]["action_dim"], device)
    model.load_state_dict(ckpt["state"])
    return model.eval()


def save_policy(out: Path | str, ckpt: dict, summary: dict) -> Path:
    """``<out>/policy.pt`` and ``<out>/train.json`` built beside ``out`` and swapped in as one folder:
    a kill never leaves a truncated policy, nor a policy of one run beside another run's summary."""
    out = Path(out)
    with atomic_dir(out) as building:
        atomic_torch_save(ckpt, building / POLICY_FILE)
        atomic_write_text(building / SUMMARY_FILE, json.dumps(summary, indent=2, default=str) + "\n")
    return out / POLICY_FILE


def read_policy(policy_dir: Path | str, device: str = "cpu") -> tuple[BatchedIQL, dict]:
    """The policy of a folder written by :func:`save_policy` and its metadata; a missing, truncated
    or foreign checkpoint is one ArtifactError naming the file."""
    path = Path(policy_dir) / POLICY_FILE
    ckpt = read_checkpoint(path, device, keys=("state", "cfg", "seeds", "meta"))
    try:
        return load_policy(ckpt, device), ckpt["meta"]
    except (KeyError, RuntimeError, ValueError) as err:  # shapes or config that this code cannot rebuild
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ArtifactError(f"{path}: cannot rebuild the policy ({reason})") from None


def _tuples(value):
    return {k: _tuples(v) for k, v in value.items()} if isinstance(value, dict) else tuple(value) if isinstance(value, list) else value


# ----------------------------------------------------------------------------------------------
# The training run of `pearl policy` (IQL) and `pearl ipl`.


def write_not_applicable(out: Path, curves: Path, reason: str) -> str:
    """A policy folder holding the record, and a learning curve without points."""
    not_applicable.write_folder(out, out.name, reason)
    write_curve([], [], curves)
    return f"wrote {out}: not applicable ({reason})"


def train_with_curve(model: BatchedIQL, train: Callable[[Callable], list[dict]], store: Store, cfg: Config,
                     device: str) -> tuple[list[dict], float]:
    """Run ``train(curve_success)``: ``curve_success(model)`` rolls every seed out for
    ``eval.curve_episodes`` episodes of the store's task. Returns the curve and the training time."""
    n, episodes = model.num_seeds, cfg.eval.curve_episodes
    pool = make_pool(store.attrs["task"], cfg.eval, n * episodes)
    check_env_dims(store, pool)

    def curve_success(m: BatchedIQL):
        return evaluate_policies(torch_policy(m.act, device), n, episodes, pool, cfg.eval.env_seed).success_rate

    start = time.perf_counter()
    try:
        curve = train(curve_success)
        elapsed = time.perf_counter() - start
    finally:
        pool.close()  # also when training fails: the pool's environments hold renderer and simulator state
    return curve, elapsed


def save_run(model: BatchedIQL, meta: dict, curve: list[dict], steps: int, out: Path, curves: Path, stage: str,
             elapsed: float, device: str, **timing: object) -> str:
    """Write the policy folder, the learning curve and the timings (``timing``: more fields for the
    timings record); return the summary line."""
    seeds = model.seeds
    summary = {"run": out.name, "seeds": seeds, "steps": steps,  # no clock, no host: a DVC out
               "matmul_dtype": model.cfg.matmul_dtype,  # as run: iql.matmul_dtype auto resolves per device
               "final_curve_success": curve[-1]["success"] if curve else None, **meta}
    save_policy(out, checkpoint(model, meta), summary)
    tsv, js = write_curve(curve, seeds, curves)
    write_timings(out.name, stage, train_seconds=elapsed, device=device, seeds=len(seeds), steps=steps, **timing)
    return (f"wrote {out / POLICY_FILE}, {tsv}, {js}: {len(seeds)} seeds x {steps} steps in {elapsed:.0f} s; "
            f"last curve success {curve[-1]['success'] if curve else '-'}")
