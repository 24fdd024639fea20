"""The label-accuracy harness end to end on a tiny profile: real stores, real label methods."""

from __future__ import annotations

import json

import yaml
from typer.testing import CliRunner

from stages.cli import app
from tests.conftest import tiny_params


def test_harness_writes_rows_for_every_pair_method_and_seed_and_appends(tmp_path):
    params = tiny_params(labels={"num_labels": 12})
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    out = tmp_path / "report" / "label-accuracy"
    args = ["study", "label-accuracy", "--pair", "faucet-close:window-open", "--methods", "scripted,cpa",
            "--seeds", "0", "--recipes", "scripted", "--data-dir", str(tmp_path / "data"), "--out", str(out),
            "--params", str(tmp_path / "params.yaml")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["default_method"] == "cpa_rank"
    rows = {(r["method"], r["seed"]): r for r in report["rows"]}
    assert set(rows) == {("scripted", 0), ("cpa", 0)}
    assert rows[("scripted", 0)]["accuracy"] == 1.0 and rows[("scripted", 0)]["data"] == "scripted"
    assert 0.0 <= rows[("cpa", 0)]["orientation_share"] <= 1.0 and rows[("cpa", 0)]["num_labels"] == 12
    assert "faucet-close->window-open" in out.with_suffix(".md").read_text()
    # a second run appends a variant and reuses the cached stores
    again = CliRunner().invoke(app, args[:4] + ["--methods", "cpa", "--variant", "cpa_eps=cpa_fused:alpha=0.9",
                                                  "--append"] + args[6:])
    assert again.exit_code == 0, again.output
    methods = sorted(r["method"] for r in json.loads(out.with_suffix(".json").read_text())["rows"])
    assert methods == ["cpa", "cpa_eps", "scripted"]
    # a collector change no longer reuses the cache silently: the run names the params that differ
    params["target"]["scripted"]["random_hold"] += 1
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    stale = CliRunner().invoke(app, args)
    assert stale.exit_code == 2
    assert "collected with other params (target.scripted.random_hold)" in stale.output


def test_harness_rejects_an_unknown_method(tmp_path):
    result = CliRunner().invoke(app, ["study", "label-accuracy", "--methods", "magic", "--out", str(tmp_path / "x")])
    assert result.exit_code == 2 and "unknown label method 'magic'" in result.output


def test_rows_name_the_data_their_suite_collected():
    """Meta-World follows the recipe; Robomimic's targets come from its own collector whatever the recipe."""
    from pipeline.label_accuracy import data_name
    from tests.conftest import tiny_config

    cfg = tiny_config(target={"collector": "curriculum"})
    assert data_name("window-open", "curriculum", cfg) == "curriculum"
    assert data_name("lift-mh", "curriculum", cfg) == "robomimic-scripted-mh"
    assert data_name("window-open", "pebble", cfg) == "pebble"


def test_harness_keeps_per_target_label_counts_of_its_targets(tmp_path):
    """The paper's per-target counts apply to the plan's targets; those of other targets are dropped
    (they would fail validation: not a target of the plan)."""
    from pipeline.label_accuracy import HarnessPlan, recipe_config

    params = tiny_params(labels={"num_labels": 12, "num_labels_by_target": {"window-open": 20}})
    plan = HarnessPlan((("faucet-close", "window-open"), ("button-press", "door-close")), ("cpa",), (0,), ("scripted",), {}, tmp_path)
    cfg = recipe_config(params, "scripted", 0, plan)
    assert cfg.labels.count_for("window-open") == 20 and cfg.labels.count_for("door-close") == 12
    only_door = HarnessPlan((("button-press", "door-close"),), ("cpa",), (0,), ("scripted",), {}, tmp_path)
    assert recipe_config(params, "scripted", 0, only_door).labels.num_labels_by_target == {}
