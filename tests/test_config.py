"""params.yaml validation: one clear error naming the key, the value and what is allowed."""

from __future__ import annotations

import pytest
import yaml

from pipeline.config import ConfigError, load_config, parse_config


def _error(data: dict) -> str:
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    return str(info.value)


def test_defaults_validate():
    cfg = parse_config({})
    assert cfg.source.num_trajectories == 4 and cfg.source.segment_length == 50


def test_bad_type_names_key_and_value():
    msg = _error({"source": {"num_trajectories": "four"}})
    assert "source.num_trajectories" in msg and "'four'" in msg and "integer" in msg


def test_float_where_int_is_expected_is_rejected():
    assert "source.num_trajectories" in _error({"source": {"num_trajectories": 4.0}})


def test_out_of_range_names_the_bound():
    msg = _error({"source": {"num_trajectories": 1}})
    assert "source.num_trajectories = 1" in msg and "greater than or equal to 2" in msg


def test_unknown_task_lists_valid_names():
    msg = _error({"targets": ["window-opne"]})
    assert "window-opne" in msg and "window-open" in msg and "drawer-open" in msg


def test_unknown_key_lists_allowed_keys():
    msg = _error({"target": {"colector": "scripted"}})
    assert "target.colector: unknown key" in msg and "collector" in msg


def test_unknown_top_level_key():
    assert "unknown key" in _error({"sourse": {}})


def test_enum_lists_allowed_values():
    msg = _error({"target": {"collector": "magic"}})
    assert "'scripted'" in msg and "'pebble'" in msg


def test_several_errors_reported_together():
    msg = _error({"seed": -1, "device": "tpu"})
    assert "seed" in msg and "device" in msg and "2 invalid" in msg


def test_cross_field_check():
    assert "segment_length" in _error({"target": {"episode_length": 40, "segment_length": 50}})


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("source: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)


def test_repo_params_is_the_quick_profile(repo_root):
    params = yaml.safe_load((repo_root / "params.yaml").read_text())
    quick = yaml.safe_load((repo_root / "profiles" / "quick.yaml").read_text())
    assert params == quick, "params.yaml must equal profiles/quick.yaml in the repository"
    assert load_config(repo_root / "params.yaml").profile == "quick"


def _keys(data, prefix=""):
    if isinstance(data, dict):
        return {k for key, v in data.items() for k in _keys(v, f"{prefix}{key}.")} | {prefix.rstrip(".")}
    return {prefix.rstrip(".")}


def test_paper_profile_validates_and_matches_structure(repo_root):
    paper = load_config(repo_root / "profiles" / "paper.yaml")
    assert paper.profile == "paper"
    assert set(paper.sources) == {"button-press", "faucet-close", "square-mh"}
    quick = yaml.safe_load((repo_root / "profiles" / "quick.yaml").read_text())
    paper_raw = yaml.safe_load((repo_root / "profiles" / "paper.yaml").read_text())
    # maps keyed by run or task names differ between the profiles by design
    free_form = ("runs", "ipl_runs", "target.pebble.budgets", "labels.num_labels_by_target", "robomimic.hdf5_paths")
    structure = [{k for k in _keys(d) if not any(k == f or k.startswith(f + ".") for f in free_form)} for d in (quick, paper_raw)]
    assert structure[0] == structure[1], f"profiles must set the same keys: {structure[0] ^ structure[1]}"
