"""Meta-World's collectors with the suite signature (pipeline/suites/base.py): each records the
params it read. Imported lazily: PEBBLE brings torch."""

from __future__ import annotations

from pathlib import Path

from pipeline.config import to_params


def source_dataset(task: str, cfg) -> tuple[dict, dict]:
    from pipeline.collect.source import collect_source

    arrays, attrs = collect_source(task, cfg.source, cfg.seed)
    attrs["params"] = {"seed": cfg.seed, "source": to_params(cfg.source)}
    return arrays, attrs


def scripted_target(task: str, cfg, out: Path, data_dir: Path) -> tuple[dict, dict]:
    from pipeline.collect.scripted import collect_scripted

    arrays, attrs = collect_scripted(task, cfg.target, cfg.seed)
    attrs["params"] = {"seed": cfg.seed, "target": to_params(cfg.target)}
    return arrays, attrs


def curriculum_target(task: str, cfg, out: Path, data_dir: Path) -> tuple[dict, dict]:
    from pipeline.collect.curriculum import collect_curriculum

    arrays, attrs = collect_curriculum(task, cfg.target, cfg.seed)
    attrs["params"] = {"seed": cfg.seed, "target": to_params(cfg.target)}
    return arrays, attrs


def pebble_target(task: str, cfg, out: Path, data_dir: Path) -> tuple[dict, dict]:
    from pipeline.collect.pebble import collect_pebble

    arrays, attrs = collect_pebble(task, cfg, out)  # its checkpoint lives beside `out`
    attrs["params"] = {"seed": cfg.seed, "target": to_params(cfg.target), "sac": to_params(cfg.sac)}
    return arrays, attrs
