"""The reward-model registry: the one list of kinds that the validate stage, training, the tables and provenance agree on."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from pipeline.config import ColumnConfig, ConfigError, parse_config
from pipeline.runners import validate
from pipeline.reward import registry
from pipeline.reward.train import architecture
from tests.conftest import tiny_config, tiny_params


@pytest.mark.parametrize("kind", registry.names())
def test_a_column_takes_every_registered_kind(kind):
    assert ColumnConfig(labels="scripted", reward=kind, policy="iql", seeds=1).reward == kind


def test_an_unknown_kind_in_a_cell_fails_the_validate_stage_naming_the_key_and_the_known_kinds(tmp_path):
    params = tiny_params()
    params["columns"][0]["reward"] = "ppt"
    params["runs"] = {"extra": {**params["columns"][1], "source": params["sources"][0], "target": params["targets"][0],
                                "reward": "pt_hinge"}}
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    marker = tmp_path / "params.ok"
    with pytest.raises(ConfigError) as err:
        validate.run(parse_config(params, origin=str(path)), validate.ValidatePaths(path, marker))
    known = "(known: ['pt', 'rpt', 'pt_semi'])"
    assert str(err.value) == (f"{path}: 2 invalid value(s)\n  columns.0.reward = 'ppt': unknown reward model {known}\n"
                              f"  runs.extra.reward = 'pt_hinge': unknown reward model {known}")
    assert not marker.exists()  # DVC never sees a marker for params that name no registered model


def test_the_schema_reads_no_reward_registry():
    """Only the validate stage reads the registry: registering a kind must not rerun data collection."""
    done = subprocess.run([sys.executable, "-c", "import sys, pipeline.config; print('pipeline.reward.registry' in sys.modules)"],
                          capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"


def test_titles_name_the_table_columns():
    assert [registry.title(k) for k in ("pt", "rpt", "pt_semi", "none", "retired")] == ["PT", "RPT", "PT+Semi", "IPL", "retired"]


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
