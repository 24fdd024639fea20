"""The reward models, in one table: training (pipeline/reward/train.py) and the reward stage's choices
and provenance read it.

A kind is a head of the shared Preference Transformer trunk (pipeline/reward/transformer.py: ``pt``,
preference attention and a segment score; ``rpt``, Gaussian per-step rewards), a loss on labelled
pairs, and the params groups it reads. The loss is named as ``"module:function"`` and imported only
when a model trains, so this module imports neither torch nor the losses. Its signature:
``loss(ens, batches, pairs, groups, training) -> {"loss": (S,), <more per-seed terms>}``, where
``batches`` is train.py's ``_Batches``, ``pairs (S, B)`` index the labelled pairs and ``groups`` maps a
params group's name (``pt``, ``rpt``, ``pt_semi``) to its validated section.

To add a kind: write its loss and add one :class:`RewardModel` line below; see docs/extending.md.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable, Literal

Head = Literal["pt", "rpt"]


@dataclass(frozen=True)
class RewardModel:
    name: str
    head: Head  # the transformer's output layer
    loss: str  # "module:function", see the module docstring
    params: tuple[str, ...]  # params groups it reads besides pt (all kinds read pt: training and trunk)
    summary: str
    column: str = ""  # its name in the results table and the studies (PT, RPT, ...); empty: the kind's name

    @property
    def groups(self) -> tuple[str, ...]:
        """The params groups its runs record as provenance (dvc.yaml tracks ``pt`` and ``<kind>``)."""
        return ("pt", *self.params)

    def loss_function(self) -> Callable:
        module, _, function = self.loss.partition(":")
        return getattr(importlib.import_module(module), function)


MODELS: dict[str, RewardModel] = {m.name: m for m in (
    RewardModel("pt", "pt", "pipeline.reward.train:pt_pair_loss", (),
                "Preference Transformer: Bradley-Terry CE on the preference-attention score", "PT"),
    RewardModel("rpt", "rpt", "pipeline.reward.train:rpt_pair_loss", ("rpt",),
                "Robust PT (PEARL Eq. 7-10): CE on reward means and samples, an entropy floor", "RPT"),
    RewardModel("pt_semi", "pt", "pipeline.reward.train:pt_semi_pair_loss", ("pt_semi",),
                "PT plus SURF's confident pseudo-labels on unlabelled segment pairs", "PT+Semi"),
)}


def names() -> tuple[str, ...]:
    return tuple(MODELS)


def title(name: str) -> str:
    """A column's reward part in the tables: the kind's ``column``, ``IPL`` for none (IPL's implicit
    reward), or the name itself when no kind of that name is registered (a record of older code)."""
    if name == "none":
        return "IPL"
    return (MODELS[name].column or name) if name in MODELS else name


def get(name: str) -> RewardModel:
    if name not in MODELS:
        raise ValueError(f"unknown reward model {name!r} (known: {list(MODELS)})")
    return MODELS[name]


def provenance(cfg: Any, name: str) -> dict[str, dict]:
    """The params groups of kind ``name`` as plain JSON, by the keys params.yaml spells (``rpt.lambda``)."""
    return {group: getattr(cfg, group).model_dump(mode="json", by_alias=True) for group in get(name).groups}
