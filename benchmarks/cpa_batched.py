"""Time to produce 1000 CPA labels: the batched GW solver against one POT call per problem.

Same stores, same sampled batches, same cost matrices and solver settings (params.yaml ``cpa``);
both timings come from this one process, so the ratio is what to read, not the seconds.
Writes reports/benchmarks/cpa_batched.json.

    .venv/bin/python benchmarks/cpa_batched.py [--labels 1000] [--source ...] [--target ...]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

from pipeline.artifacts import read_store
from pipeline.config import load_config
from pipeline.labels.cpa import minmax_binarise, scale_costs, transfer_scores
from pipeline.labels.pairs import batches_needed, pairwise_cost, prepare
from pipeline.labels.gw import GWSettings, entropic_gw_batch, pot_gw_one_by_one


def costs(problems, batches, cost):
    source = pairwise_cost(problems.source_features, problems.source_features, cost)
    source = scale_costs(np.broadcast_to(source, (len(batches), *source.shape)).copy())
    feats = problems.target_features[batches]
    return source, scale_costs(pairwise_cost(feats, feats, cost))


def labels_of(plans, prefs, threshold, count):
    scores = transfer_scores(plans, prefs)
    first, second = np.triu_indices(plans.shape[2], k=1)
    return minmax_binarise(scores[:, first, second].ravel()[:count], threshold)[1]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--labels", type=int, default=1000)
    parser.add_argument("--source", default="data/source/faucet-close.zarr")
    parser.add_argument("--target", default="data/target/window-open.zarr")
    parser.add_argument("--out", default="reports/benchmarks/cpa_batched.json")
    args = parser.parse_args()
    cfg = load_config()
    problems = prepare(read_store(args.source, "source"), read_store(args.target, "target"), cfg.cpa, cfg.seed)
    batches = problems.sampler.draw(batches_needed(args.labels, cfg.cpa.batch_size))
    settings = GWSettings(cfg.cpa.epsilon, cfg.cpa.max_iter, cfg.cpa.tol, cfg.cpa.sinkhorn_max_iter,
                          cfg.cpa.sinkhorn_tol, cfg.cpa.marginal_tol)

    start = time.perf_counter()
    cost_source, cost_target = costs(problems, batches, cfg.cpa.cost)
    batched = entropic_gw_batch(cost_source, cost_target, settings)
    batched_labels = labels_of(batched.plans, problems.prefs, cfg.cpa.threshold, args.labels)
    batched_s = time.perf_counter() - start

    start = time.perf_counter()
    cost_source, cost_target = costs(problems, batches, cfg.cpa.cost)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        pot = pot_gw_one_by_one(cost_source, cost_target, settings)
    pot_labels = labels_of(pot.plans, problems.prefs, cfg.cpa.threshold, args.labels)
    pot_s = time.perf_counter() - start

    report = {
        "labels": int(len(batched_labels)), "problems": int(len(batches)), "epsilon": cfg.cpa.epsilon,
        "batched_seconds": round(batched_s, 3), "pot_per_problem_seconds": round(pot_s, 3),
        "speedup": round(pot_s / batched_s, 2),
        "max_plan_difference": float(np.abs(batched.plans - pot.plans).max()),
        "label_agreement": float(np.mean(batched_labels == pot_labels)),
        "batched_invalid_plans": int((~batched.valid).sum()), "pot_invalid_plans": int((~pot.valid).sum()),
        "note": "same batches, costs and settings; POT = ot.gromov.entropic_gromov_wasserstein (PGD, "
                "plain-domain Sinkhorn) once per problem; batched = pipeline.labels.gw (log-domain, vectorised)",
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
