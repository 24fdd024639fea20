"""similarity: task similarity of every source x target pair vs CPA accuracy (paper Appendix F.1).

Reads params (sources, targets, seed, similarity), the stores <stores-dir>/{source,target}/<task>.zarr
and the CPA label metrics <labels-dir>/<source>-<target>-cpa.json; writes a JSON report and a
Markdown table with the paper's values beside and the Pearson correlations.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors


def similarity(
    stores_dir: Path = typer.Option(Path("data"), help="holds source/<task>.zarr and target/<task>.zarr"),
    labels_dir: Path = typer.Option(Path("reports/labels"), help="holds <source>-<target>-cpa.json"),
    out: Path = typer.Option(Path("reports/similarity.json"), help="JSON report"),
    markdown: Path = typer.Option(Path("reports/similarity.md"), help="Markdown table"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Reconstruction error, JSD and VAE latent distance per pair; Pearson vs CPA accuracy
    (params: sources, targets, seed, similarity)."""
    from pipeline.atomic import atomic_write_text
    from pipeline.config import to_params

    with friendly_errors():
        cfg = config(params)
        rows = similarity_rows(cfg, stores_dir, labels_dir)
        report = build_report(rows, {"seed": cfg.seed, "similarity": to_params(cfg.similarity)})
        atomic_write_text(out, json.dumps(report, indent=2) + "\n")
        atomic_write_text(markdown, render_markdown(report))
        typer.echo(f"wrote {out} and {markdown}: {len(rows)} pairs")
        for measure, value in report["pearson"].items():
            if not measure.endswith("_pairs"):
                typer.echo(f"  pearson(cpa accuracy, {measure}) = {_fmt(value, 3)}")


def similarity_rows(cfg, stores_dir: Path, labels_dir: Path) -> list[dict]:
    """One row per (source, target); each task's RBM/VAE is trained once and reused."""
    from pipeline import similarity as sim
    from pipeline.artifacts import read_store

    sim.set_threads(cfg.similarity.threads)
    sources = {s: sim.source_task_data(read_store(stores_dir / "source" / f"{s}.zarr", "source")) for s in cfg.sources}
    targets = {t: sim.target_task_data(read_store(stores_dir / "target" / f"{t}.zarr", "target")) for t in cfg.targets}
    rbms, vaes = {}, {}

    def vae_of(data):
        if data.task not in vaes:
            vaes[data.task] = sim.fit_task_vae(data, cfg.similarity, cfg.seed)
        return vaes[data.task]

    rows = []
    for s, src in sources.items():
        for t, tgt in targets.items():
            row = {"source": s, "target": t, "pair": f"{s}->{t}", **cpa_accuracy(labels_dir, s, t),
                   "paper": sim.PAPER_TABLE.get(f"{s}->{t}")}
            reason = sim.not_applicable_reason(src, tgt)
            if reason is not None:
                row.update({"applicable": False, "reason": reason, **{m: reason for m in sim.MEASURES}})
            else:
                if s not in rbms:
                    rbms[s] = sim.fit_source_rbm(src, cfg.similarity, cfg.seed)
                row.update({"applicable": True, **sim.reconstruction_measures(rbms[s], tgt, cfg.similarity, cfg.seed),
                            **sim.latent_measures(vae_of(src), vae_of(tgt), src, tgt, cfg.similarity, cfg.seed)})
            rows.append(row)
    return rows


def cpa_accuracy(labels_dir: Path, source: str, target: str) -> dict:
    """The CPA label set's accuracy (a fraction), or None with the reason."""
    path = labels_dir / f"{source}-{target}-cpa.json"
    if not path.is_file():
        typer.secho(f"warning: {path} not found: CPA accuracy of {source}->{target} unknown "
                    f"(run `pearl labels {source} {target} cpa`)", fg=typer.colors.YELLOW, err=True)
        return {"cpa_accuracy": None, "cpa_accuracy_note": f"unknown: {path} not found"}
    accuracy = json.loads(path.read_text()).get("accuracy")
    if accuracy is None:
        return {"cpa_accuracy": None, "cpa_accuracy_note": f"unknown: {path} has no accuracy (label set not applicable?)"}
    return {"cpa_accuracy": float(accuracy)}


def build_report(rows: list[dict], params: dict) -> dict:
    from pipeline import similarity as sim

    return {"params": params, "table_latent_distance": "latent_distance (both sets encoded by the source's VAE)",
            "pairs": rows, "pearson": sim.correlations(rows), "paper_pearson": sim.PAPER_PEARSON}


def _fmt(value, digits: int) -> str:
    return f"{value:.{digits}f}" if isinstance(value, float) else ("-" if value is None else str(value))


def render_markdown(report: dict) -> str:
    lines = ["# Task similarity vs CPA accuracy (paper Appendix F.1)", "",
             "RE: mean RBM reconstruction error of the target's (s, a, s') under the source's RBM "
             "(source-standardised units); JSD: Jensen-Shannon distance between the per-transition error "
             "histograms of held-out source and target transitions; LD: latent distance under the source's "
             "VAE (the table's column); LD sym: averaged with the target's VAE. CPA acc. from "
             "<labels-dir>/<source>-<target>-cpa.json. The paper's RE scale is not reproducible; compare orderings.", "",
             "| Source | Target | RE | JSD | LD | LD sym | CPA acc. (%) | paper RE | paper LD | paper CPA acc. (%) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in report["pairs"]:
        paper = row["paper"] or {}
        acc = row["cpa_accuracy"]
        cells = ([row["reason"]] + [""] * 3) if not row["applicable"] else \
            [_fmt(row["reconstruction_error"], 1), _fmt(row["jsd"], 3), _fmt(row["latent_distance"], 2),
             _fmt(row["latent_distance_symmetric"], 2)]
        lines.append("| " + " | ".join([row["source"], row["target"], *cells,
                                        _fmt(None if acc is None else 100 * acc, 1),
                                        _fmt(paper.get("reconstruction_error"), 1), _fmt(paper.get("latent_distance"), 2),
                                        _fmt(paper.get("cpa_accuracy"), 1)]) + " |")
    pearson = report["pearson"]
    lines += ["", "| Pearson r (CPA acc. vs ...) | ours | pairs | paper |", "|---|---:|---:|---:|"]
    for measure in ("reconstruction_error", "jsd", "latent_distance", "latent_distance_symmetric"):
        lines.append(f"| {measure} | {_fmt(pearson[measure], 3)} | {pearson[f'{measure}_pairs']} | "
                     f"{_fmt(report['paper_pearson'].get(measure), 2)} |")
    return "\n".join(lines) + "\n"
