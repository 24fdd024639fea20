"""The reward-model registry: the one list of kinds that config, training and provenance agree on."""

from __future__ import annotations

import typing

import pytest

from pipeline.config import ColumnConfig
from pipeline.reward import registry
from pipeline.reward.train import architecture
from tests.conftest import tiny_config


def test_column_reward_literal_lists_the_registered_kinds():
    """config.py cannot import the registry cheaply (pipeline/reward imports torch), so its literal is a copy: keep them equal."""
    allowed = typing.get_args(ColumnConfig.model_fields["reward"].annotation)
    assert set(allowed) == set(registry.names()) | {"none"}


@pytest.mark.parametrize("kind", registry.names())
def test_each_kind_names_its_head_loss_and_params_groups(kind):
    cfg = tiny_config()
    model = registry.get(kind)
    assert callable(model.loss_function())
    assert architecture(kind, cfg.pt, cfg.rpt, obs_dim=3, action_dim=2, segment_length=4).head == model.head
    recorded = registry.provenance(cfg, kind)
    assert list(recorded) == ["pt", *model.params] and recorded["pt"] == cfg.pt.model_dump(mode="json")
    if kind == "rpt":
        assert "lambda" in recorded["rpt"]  # params.yaml's spelling, not the field name lambda_


def test_an_unknown_kind_is_one_error_naming_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown reward model 'ppt' \(known: \['pt', 'rpt', 'pt_semi'\]\)"):
        registry.get("ppt")
