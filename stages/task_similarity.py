"""task-similarity: task similarity of every source x target pair vs CPA accuracy (paper Appendix F.1)."""

from __future__ import annotations

from pathlib import Path

import typer

from stages.common import PARAMS_OPTION, config, friendly_errors


def task_similarity(
    stores_dir: Path = typer.Option(Path("data"), help="holds source/<task>.zarr and target/<task>.zarr"),
    labels_dir: Path = typer.Option(Path("reports/labels"), help="holds <source>-<target>-cpa.json"),
    out: Path = typer.Option(Path("reports/task_similarity.json"), help="JSON report"),
    markdown: Path = typer.Option(Path("reports/task_similarity.md"), help="Markdown table"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Reconstruction error, JSD and VAE latent distance per pair; Pearson vs CPA accuracy
    (params: sources, targets, seed, task_similarity)."""
    from pipeline.runners.task_similarity import TaskSimilarityPaths, run

    with friendly_errors():
        cfg = config(params)
        typer.echo(run(cfg, TaskSimilarityPaths(stores_dir, labels_dir, out, markdown)))
