"""Robomimic's collectors with the suite signature (pipeline/suites/base.py): each records the params
it read. Imported lazily: robosuite comes with the first env."""

from __future__ import annotations

from pathlib import Path

from pipeline.config import to_params


def source_dataset(task: str, cfg) -> tuple[dict, dict]:
    """The best MH demos' windows plus random trajectories (pipeline/collect/robomimic_source.py)."""
    from pipeline.collect.robomimic_source import collect_robomimic_source

    arrays, attrs = collect_robomimic_source(task, cfg)
    attrs["params"] = {"seed": cfg.seed, "robomimic": to_params(cfg.robomimic)}
    return arrays, attrs


def scripted_mh_target(task: str, cfg, out: Path, data_dir: Path) -> tuple[dict, dict]:
    """Generated MH demos, written to ``<data_dir>/robomimic/<task>.hdf5`` in Robomimic's layout first."""
    from pipeline.collect.robomimic_mh import collect_scripted_mh

    arrays, attrs = collect_scripted_mh(task, cfg, Path(data_dir) / "robomimic" / f"{task}.hdf5")
    attrs["params"] = {"seed": cfg.seed, "robomimic": to_params(cfg.robomimic)}
    return arrays, attrs


def file_target(task: str, cfg, out: Path, data_dir: Path) -> tuple[dict, dict]:
    """A real ``low_dim.hdf5`` from ``robomimic.hdf5_paths``."""
    from pipeline.collect.robomimic_hdf5 import collect_robomimic_hdf5

    arrays, attrs = collect_robomimic_hdf5(task, cfg)
    attrs["params"] = {"seed": cfg.seed, "robomimic": to_params(cfg.robomimic)}
    return arrays, attrs
