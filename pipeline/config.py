"""The typed, validated view of params.yaml.

params.yaml is the single source of every knob. :func:`load_config` validates it once, before any
work starts, and raises one :class:`ConfigError` that names each bad key, its value and what is
allowed. Unknown keys are errors: a typo must never be silently ignored.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

DEFAULT_PARAMS = Path("params.yaml")


class ConfigError(ValueError):
    """params.yaml is invalid; the message names the key, the value and what is allowed."""


class Section(BaseModel):
    """Base of every config section: immutable, no unknown keys, no type coercion surprises."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _check_metaworld_task(task: str) -> str:
    from pipeline.envs.metaworld import UnknownTaskError, check_task

    try:
        return check_task(task)
    except UnknownTaskError as err:
        raise ValueError(str(err)) from None


class SourceConfig(Section):
    """Source preference dataset: M trajectories of length H, half expert, half random."""

    num_trajectories: int = Field(4, ge=2, le=1024, description="M: trajectories per source task")
    segment_length: int = Field(50, ge=2, le=500, description="H: steps per trajectory")
    expert_fraction: float = Field(0.5, ge=0.0, le=1.0, description="share of scripted-expert trajectories")


class ScriptedTargetConfig(Section):
    """The scripted mixed-quality collector (the IPL recipe): the expert under graded corruption.

    A level is a probability of replacing the expert's action by a uniform random one, held for
    ``random_hold`` steps so the arm really drifts off (Gaussian noise alone barely hurts: the
    expert still succeeds on 95-100% of episodes with std 1.0).
    """

    random_action_probs: tuple[float, ...] = Field((0.0, 0.1, 0.2, 0.3), min_length=1)
    episodes_per_level: int = Field(4, ge=1, le=100000)
    random_episodes: int = Field(2, ge=0, le=100000, description="episodes of a uniform random policy")
    random_hold: int = Field(10, ge=1, le=500, description="steps a random action is held")
    action_noise_std: float = Field(0.1, ge=0.0, le=10.0, description="Gaussian noise on expert actions")

    @field_validator("random_action_probs")
    @classmethod
    def _probabilities(cls, probs: tuple[float, ...]) -> tuple[float, ...]:
        bad = [p for p in probs if not 0.0 <= p <= 1.0]
        if bad:
            raise ValueError(f"every level must be a probability in [0, 1], got {bad}")
        return probs


class TargetConfig(Section):
    """Target offline dataset and its candidate segment set."""

    collector: Literal["scripted", "pebble"] = "scripted"
    episode_length: int = Field(500, ge=10, le=500)
    segment_length: int = Field(50, ge=2, le=500, description="H of the candidate segments")
    num_segments: int = Field(500, ge=2, le=10_000_000, description="candidate segments drawn for labelling")
    scripted: ScriptedTargetConfig = ScriptedTargetConfig()

    @model_validator(mode="after")
    def _segments_fit(self) -> "TargetConfig":
        if self.segment_length > self.episode_length:
            raise ValueError(
                f"segment_length={self.segment_length} exceeds episode_length={self.episode_length}"
            )
        return self


class Config(Section):
    """Everything in params.yaml."""

    profile: Literal["quick", "paper"] = "quick"
    seed: int = Field(0, ge=0, le=2**31 - 1)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    sources: tuple[str, ...] = Field(("faucet-close",), min_length=1, description="source tasks (a DVC matrix axis)")
    targets: tuple[str, ...] = Field(("window-open",), min_length=1, description="target tasks (a DVC matrix axis)")
    source: SourceConfig = SourceConfig()
    target: TargetConfig = TargetConfig()

    @field_validator("sources", "targets")
    @classmethod
    def _known_tasks(cls, tasks: tuple[str, ...]) -> tuple[str, ...]:
        for task in tasks:
            _check_metaworld_task(task)
        if len(set(tasks)) != len(tasks):
            raise ValueError(f"task list has duplicates: {list(tasks)}")
        return tasks


def _format_errors(err: ValidationError, origin: str) -> str:
    lines = [f"{origin}: {err.error_count()} invalid value(s)"]
    for item in err.errors():
        key = ".".join(str(p) for p in item["loc"]) or "<top level>"
        if item["type"] == "extra_forbidden":
            parent = _section_at(item["loc"][:-1])
            allowed = ", ".join(parent.model_fields) if parent else "?"
            lines.append(f"  {key}: unknown key (allowed here: {allowed})")
            continue
        value = item.get("input")
        lines.append(f"  {key} = {value!r}: {item['msg']}")
    return "\n".join(lines)


def _section_at(loc: tuple) -> type[BaseModel] | None:
    """The model class that a location path points into, for 'allowed keys' hints."""
    model: type[BaseModel] = Config
    for part in loc:
        field = model.model_fields.get(str(part))
        annotation = getattr(field, "annotation", None)
        if not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
            return None
        model = annotation
    return model


def _tuples(value: Any) -> Any:
    """YAML gives lists; the frozen models hold tuples."""
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def parse_config(data: dict[str, Any], origin: str = "params") -> Config:
    """Validate a params mapping; raise :class:`ConfigError` naming every bad key."""
    if not isinstance(data, dict):
        raise ConfigError(f"{origin}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return Config.model_validate(_tuples(data))
    except ValidationError as err:
        raise ConfigError(_format_errors(err, origin)) from None


def load_params(path: Path | str = DEFAULT_PARAMS) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: params file not found (run from the repository root)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    return data or {}


def load_config(path: Path | str = DEFAULT_PARAMS) -> Config:
    """Read and validate params.yaml."""
    return parse_config(load_params(path), origin=str(path))


def to_params(section: BaseModel) -> dict[str, Any]:
    """Plain-JSON view of a section, recorded as provenance in every artifact."""
    return section.model_dump(mode="json")


def resolve_device(device: str) -> str:
    """``auto`` means CUDA when present; everything also runs on CPU."""
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"
