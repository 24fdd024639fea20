"""validate: the params file went through the schema (config loading); write the marker DVC tracks."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.atomic import atomic_write_text
from pipeline.config import Config, ConfigError, report_column_clashes

MARKER = "params validated\n"  # constant: a valid edit must not rerun the stages that depend on it


@dataclass(frozen=True)
class ValidatePaths:
    params: Path  # the file that was validated (named in the summary)
    out: Path | None = None  # the marker file; None: write nothing


def run(cfg: Config, paths: ValidatePaths) -> str:
    check_reward_kinds(cfg, paths.params)
    check_report_columns(cfg, paths.params)
    if paths.out is not None:
        atomic_write_text(paths.out, MARKER)
    return (f"{paths.params}: valid ({len(cfg.sources)} sources, {len(cfg.targets)} targets, "
            f"{len(cfg.labels.methods)} label methods)")


def check_reward_kinds(cfg: Config, params: Path) -> None:
    """Every IQL cell's ``reward`` is a kind of pipeline/reward/registry.py. The schema checks only its
    spelling: were config to read the registry, every stage would depend on it, and registering a
    reward model would rerun data collection and labels. Here, only this stage does; its marker is
    constant, so a valid edit reruns nothing after it."""
    from pipeline.reward import registry

    cells = [(f"columns.{i}.reward", c.reward) for i, c in enumerate(cfg.columns)]
    cells += [(f"runs.{name}.reward", r.reward) for name, r in cfg.runs.items()]
    _refuse(params, [f"{key} = {kind!r}: unknown reward model (known: {list(registry.names())})"
                     for key, kind in cells if kind not in registry.names()])


def check_report_columns(cfg: Config, params: Path) -> None:
    """No two table columns render to one report column name (the report keys cells on it). Here,
    not in the schema, for the reason above: the names read the reward registry."""
    from pipeline.report import column_for

    _refuse(params, report_column_clashes(cfg, column_for))


def _refuse(params: Path, bad: list[str]) -> None:
    if bad:
        raise ConfigError(f"{params}: {len(bad)} invalid value(s)\n" + "\n".join(f"  {b}" for b in bad))
