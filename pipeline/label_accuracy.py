"""The label-accuracy harness: every paper pair x label method x seed x data recipe, no training.

For each data recipe (a target collector: ``scripted``, ``curriculum``, or ``pebble`` run stores
given by path) and seed, the source and target stores are collected once into
``<data_dir>/<recipe>/seed<s>/`` (reused when present: delete the folder after a code change)
and every method labels the same seeded pairs. A row records accuracy against the oracle (overall,
across and within the K-means clusters), the orientation share (methods with GW plans), the
labelling time and the label count.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline.artifacts import ArtifactError, read_store, write_store
from pipeline.config import Config, parse_config, to_params
from pipeline.labels.pairs import prepare

METAWORLD_PAIRS = tuple((s, t) for s in ("button-press", "faucet-close")
                        for t in ("window-open", "door-close", "drawer-open", "sweep-into"))
ROBOMIMIC_PAIRS = (("square-mh", "lift-mh"), ("square-mh", "can-mh"))
RECIPES = ("scripted", "curriculum")


@dataclass(frozen=True)
class HarnessPlan:
    pairs: tuple[tuple[str, str], ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    recipes: tuple[str, ...]
    pebble_stores: dict[str, Path]  # target task -> a PEBBLE run's store (recipe "pebble")
    data_dir: Path
    variants: tuple[tuple[str, str, dict], ...] = ()  # (row name, method, {dotted key under labels.<method>: value})


def recipe_config(params: dict[str, Any], recipe: str, seed: int, plan: HarnessPlan) -> Config:
    """The params with this seed, recipe, the plan's tasks and methods (validated). Per-target label
    counts (``labels.num_labels_by_target``, e.g. the paper's 500 for lift-mh) are kept for the
    plan's targets: the others' would name tasks that are no longer targets."""
    data = json.loads(json.dumps(params))
    data["seed"] = seed
    data["sources"] = sorted({s for s, _ in plan.pairs})
    data["targets"] = sorted({t for _, t in plan.pairs})
    data["labels"]["methods"] = list(plan.methods)
    counts = data["labels"]["num_labels_by_target"]
    data["labels"]["num_labels_by_target"] = {t: n for t, n in counts.items() if t in data["targets"]}
    if recipe in ("scripted", "curriculum"):
        data["target"]["collector"] = recipe
    data.update(runs={}, ipl_runs={}, columns=[], ipl_columns=[])  # labels only: no table cells
    return parse_config(data, origin=f"label-accuracy ({recipe}, seed {seed})")


def variant_config(cfg: Config, method: str, overrides: dict) -> Config:
    """``cfg`` with ``labels.<method>.<key>`` overridden (validated like params.yaml)."""
    data = cfg.model_dump(mode="json", by_alias=True)
    data["labels"][method].update(overrides)
    return parse_config(data, origin=f"variant of {method}")


def _store(path: Path, kind: str, make: Callable[[], tuple[dict, dict]], cfg: Config):
    if not path.exists():
        arrays, attrs = make()
        write_store(path, kind, arrays, attrs)
    store = read_store(path, kind)
    stale = stale_params(store.attrs.get("params", {}), cfg)
    if stale:
        raise ArtifactError(f"{path}: cached {kind} store was collected with other params ({', '.join(stale)}); "
                            "delete it or pass another --data-dir")
    return store


def stale_params(recorded: dict, cfg: Config) -> list[str]:
    """The keys of a store's recorded params (``attrs["params"]``: seed and the sections its
    collector read; plain JSON, as ``to_params``) whose values differ from ``cfg``'s, as dotted names."""
    def flat(value, prefix: str) -> dict[str, Any]:
        if isinstance(value, dict):
            return {k: v for key, item in value.items() for k, v in flat(item, f"{prefix}.{key}").items()}
        return {prefix: value}

    stale = []
    for section, value in recorded.items():
        current = cfg.seed if section == "seed" else to_params(getattr(cfg, section))
        old, new = flat(value, section), flat(current, section)
        stale += sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
    return stale


def source_store(task: str, cfg: Config, folder: Path):
    """The task's source store in ``folder``, collected by its suite (as the source stage) if missing."""
    from pipeline.suites.collect import collect_source

    return _store(folder / "source" / f"{task}.zarr", "source", lambda: collect_source(task, cfg), cfg)


def target_store(task: str, cfg: Config, recipe: str, folder: Path, plan: HarnessPlan):
    """A PEBBLE run's store, or the task's target store in ``folder`` collected by its suite with the
    recipe's collector (Meta-World: ``recipe_config`` sets it; Robomimic: ``robomimic.collector``)."""
    if recipe == "pebble":
        return read_store(plan.pebble_stores[task], "target")
    from pipeline.suites.collect import collect_target

    out = folder / "target" / f"{task}.zarr"
    return _store(out, "target", lambda: collect_target(task, cfg, out, data_dir=folder), cfg)


def label_row(method: str, source, target, cfg: Config, recipe: str, problems) -> dict:
    """Label one pair with one method (on the pair's prepared problems) and measure it."""
    from pipeline.labels.methods import build_labels
    from pipeline.labels.metrics import label_metrics

    from pipeline.labels.similarity import NotApplicableError

    start = time.perf_counter()
    row = {"source": source.attrs["task"], "target": target.attrs["task"], "method": method, "seed": cfg.seed, "data": recipe}
    try:
        labels, _ = build_labels(method, source, target, cfg, problems)
    except NotApplicableError as err:  # e.g. PT+Sim across observation sizes: a row that says why, not a crash
        return {**row, "accuracy": None, "accuracy_cross_cluster": None, "accuracy_within_cluster": None,
                "orientation_share": None, "num_labels": 0, "predicted_ties": None, "seconds": 0.0, "not_applicable": str(err)}
    seconds = time.perf_counter() - start
    metrics = label_metrics(labels, source.attrs["task"], target.attrs["task"], method)
    return {**row, "accuracy": metrics["accuracy"],
            "accuracy_cross_cluster": metrics["accuracy_cross_cluster"],
            "accuracy_within_cluster": metrics["accuracy_within_cluster"],
            "orientation_share": metrics.get("orientation_share"), "num_labels": metrics["num_labels"],
            "predicted_ties": metrics["predicted_ties"], "seconds": round(seconds, 3)}


def data_name(task: str, recipe: str, cfg: Config) -> str:
    """A row's data: the recipe, or where the task's suite ignores it (Robomimic's own collector,
    ``robomimic.collector``) that suite's collector, e.g. ``robomimic-scripted-mh``."""
    from pipeline.suites import suite_for

    suite = suite_for(task)
    collector = suite.target_collector(cfg)
    if recipe == "pebble" or collector == recipe:
        return recipe
    return f"{suite.name}-{collector.replace('_', '-')}"


def run_harness(params: dict[str, Any], plan: HarnessPlan, progress: Callable[[dict], None] = lambda row: None) -> list[dict]:
    rows = []
    for recipe in plan.recipes:
        pairs = [p for p in plan.pairs if recipe != "pebble" or p[1] in plan.pebble_stores]
        for seed in plan.seeds:
            cfg = recipe_config(params, recipe, seed, plan)
            folder = plan.data_dir / ("scripted" if recipe == "pebble" else recipe) / f"seed{seed}"
            for source_task, target_task in pairs:
                source = source_store(source_task, cfg, folder)
                target = target_store(target_task, cfg, recipe, folder, plan)
                problems = prepare(source, target, cfg.cpa, cfg.seed)  # K-means once per pair and seed
                jobs = [(m, m, cfg) for m in plan.methods]
                jobs += [(name, m, variant_config(cfg, m, o)) for name, m, o in plan.variants]
                data = data_name(target_task, recipe, cfg)
                for name, method, method_cfg in jobs:
                    row = {**label_row(method, source, target, method_cfg, data, problems), "method": name}
                    rows.append(row)
                    progress(row)
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    """Mean and std over seeds per (data, pair, method)."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["data"], f"{row['source']}->{row['target']}", row["method"]), []).append(row)
    out = []
    for (data, pair, method), members in groups.items():
        def stat(key):
            values = [m[key] for m in members if m[key] is not None and not np.isnan(m[key])]
            return (float(np.mean(values)), float(np.std(values))) if values else (None, None)
        acc, acc_std = stat("accuracy")
        out.append({"data": data, "pair": pair, "method": method, "seeds": len(members), "accuracy": acc,
                    "accuracy_std": acc_std, "cross": stat("accuracy_cross_cluster")[0],
                    "within": stat("accuracy_within_cluster")[0], "orientation": stat("orientation_share")[0],
                    "seconds": stat("seconds")[0]})
    return out


def _pct(value) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


SOURCE_FREE_BASELINES = ("random_prior", "proximity_prior")


def markdown(rows: list[dict], default_method: str, baselines: tuple[str, ...] = SOURCE_FREE_BASELINES) -> str:
    summary = summarise(rows)
    lines = ["# Label accuracy (no training): every pair x method x seed x data recipe", "",
             f"Default aligner: `{default_method}`. Accuracy % against the oracle, mean ± std over seeds; "
             "cross / within: the K-means clusters; orient.: the source experts' plan mass on the "
             "higher-return cluster (methods with plans). Produced by `pearl study label-accuracy`.", ""]
    for data in dict.fromkeys(r["data"] for r in summary):
        mine = [r for r in summary if r["data"] == data]
        methods = list(dict.fromkeys(r["method"] for r in mine))
        pairs = list(dict.fromkeys(r["pair"] for r in mine))
        lines += [f"## Data: {data}", "", "| pair | " + " | ".join(methods) + " |",
                  "| --- |" + " --- |" * len(methods)]
        cell = {(r["pair"], r["method"]): r for r in mine}
        for pair in pairs:
            values = []
            for m in methods:
                r = cell.get((pair, m))
                values.append("-" if r is None or r["accuracy"] is None else
                              f"{_pct(r['accuracy'])} ± {_pct(r['accuracy_std'])}")
            lines.append(f"| {pair} | " + " | ".join(values) + " |")
        means = []
        for m in methods:
            accs = [cell[(p, m)]["accuracy"] for p in pairs if (p, m) in cell and cell[(p, m)]["accuracy"] is not None]
            means.append(f"**{_pct(np.mean(accs))}** (min {_pct(min(accs))})" if accs else "-")
        lines += ["| mean over pairs (min pair) | " + " | ".join(means) + " |", ""]
        lines += ["| pair, method | cross | within | orient. | seconds |", "| --- | --- | --- | --- | --- |"]
        for r in mine:
            lines.append(f"| {r['pair']}, {r['method']} | {_pct(r['cross'])} | {_pct(r['within'])} | "
                         f"{_pct(r['orientation'])} | {r['seconds']:.2f} |")
        for baseline in (b for b in baselines if b in methods):
            lines += ["", f"Transfer minus the source-free `{baseline}` (points), per pair:", "",
                      "| pair | " + " | ".join(m for m in methods if m != baseline) + " |",
                      "| --- |" + " --- |" * (len(methods) - 1)]
            for pair in pairs:
                base = cell.get((pair, baseline))
                diffs = []
                for m in methods:
                    if m == baseline:
                        continue
                    r = cell.get((pair, m))
                    ok = r and base and r["accuracy"] is not None and base["accuracy"] is not None
                    diffs.append(f"{100 * (r['accuracy'] - base['accuracy']):+.1f}" if ok else "-")
                lines.append(f"| {pair} | " + " | ".join(diffs) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"
