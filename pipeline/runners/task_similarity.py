"""task-similarity: task similarity of every source x target pair vs CPA accuracy (paper Appendix F.1).

Reads the params (sources, targets, seed, task_similarity), the stores
<stores-dir>/{source,target}/<task>.zarr and the CPA label metrics <labels-dir>/<source>-<target>-cpa.json;
writes a JSON report and a Markdown table with the paper's values beside and the Pearson correlations.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from pipeline.artifacts import read_store
from pipeline.atomic import atomic_write_text
from pipeline.config import Config, to_params


@dataclass(frozen=True)
class TaskSimilarityPaths:
    stores_dir: Path  # holds source/<task>.zarr and target/<task>.zarr
    labels_dir: Path  # holds <source>-<target>-cpa.json
    out: Path  # JSON report
    markdown: Path  # Markdown table


def run(cfg: Config, paths: TaskSimilarityPaths) -> str:
    """Reconstruction error, JSD and VAE latent distance per pair, their Pearson r with CPA accuracy."""
    from pipeline import task_similarity as sim

    rows = similarity_rows(cfg, paths.stores_dir, paths.labels_dir)
    report = sim.build_report(rows, {"seed": cfg.seed, "task_similarity": to_params(cfg.task_similarity)})
    atomic_write_text(paths.out, json.dumps(report, indent=2) + "\n")
    atomic_write_text(paths.markdown, sim.render_markdown(report))
    lines = [f"wrote {paths.out} and {paths.markdown}: {len(rows)} pairs"]
    lines += [f"  pearson(cpa accuracy, {measure}) = {sim.format_value(value, 3)}"
              for measure, value in report["pearson"].items() if not measure.endswith("_pairs")]
    return "\n".join(lines)


def similarity_rows(cfg: Config, stores_dir: Path, labels_dir: Path) -> list[dict]:
    """One row per (source, target); each task's RBM/VAE is trained once and reused."""
    from pipeline import task_similarity as sim

    params = cfg.task_similarity
    sim.set_threads(params.threads)
    sources = {s: sim.source_task_data(read_store(stores_dir / "source" / f"{s}.zarr", "source")) for s in cfg.sources}
    targets = {t: sim.target_task_data(read_store(stores_dir / "target" / f"{t}.zarr", "target")) for t in cfg.targets}
    rbms, vaes = {}, {}

    def vae_of(data):
        if data.task not in vaes:
            vaes[data.task] = sim.fit_task_vae(data, params, cfg.seed)
        return vaes[data.task]

    rows = []
    for s, src in sources.items():
        for t, tgt in targets.items():
            row = {"source": s, "target": t, "pair": f"{s}->{t}", **cpa_accuracy(labels_dir, s, t),
                   "paper": sim.PAPER_TABLE.get(f"{s}->{t}")}
            reason = sim.unmeasurable_reason(src, tgt)
            if reason is not None:
                row.update({"applicable": False, "reason": reason, **{m: reason for m in sim.MEASURES}})
            else:
                if s not in rbms:
                    rbms[s] = sim.fit_source_rbm(src, params, cfg.seed)
                row.update({"applicable": True, **sim.reconstruction_measures(rbms[s], tgt, params, cfg.seed),
                            **sim.latent_measures(vae_of(src), vae_of(tgt), src, tgt, params, cfg.seed)})
            rows.append(row)
    return rows


def cpa_accuracy(labels_dir: Path, source: str, target: str) -> dict:
    """The CPA label set's accuracy (a fraction), or None with the reason (and a warning on stderr)."""
    path = labels_dir / f"{source}-{target}-cpa.json"
    if not path.is_file():
        print(f"warning: {path} not found: CPA accuracy of {source}->{target} unknown "
              f"(run `pearl labels {source} {target} cpa`)", file=sys.stderr)
        return {"cpa_accuracy": None, "cpa_accuracy_note": f"unknown: {path} not found"}
    accuracy = json.loads(path.read_text()).get("accuracy")
    if accuracy is None:
        return {"cpa_accuracy": None, "cpa_accuracy_note": f"unknown: {path} has no accuracy (label set not applicable?)"}
    return {"cpa_accuracy": float(accuracy)}
