"""params.yaml validation: one clear error naming the key, the value and what is allowed."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from pipeline.config import Config, ConfigError, cross_suite, load_config, parse_config, report_column_clashes
from pipeline.profiles import merge_params, profile_params
from tests.conftest import QUICK_PROFILE, tiny_params


COLUMN = {"labels": "cpa", "reward": "rpt", "policy": "iql", "seeds": 2}


def _error(data: dict) -> str:
    """The error of the quick profile with ``data`` deep-merged in."""
    with pytest.raises(ConfigError) as info:
        parse_config(tiny_params(**data))
    return str(info.value)


def test_quick_profile_validates():
    cfg = load_config(QUICK_PROFILE)
    assert cfg.source.num_trajectories == 4 and cfg.source.segment_length == 50 and cfg.pt.embed_dim == 64


def test_empty_params_file_lists_every_missing_key(tmp_path):
    empty = tmp_path / "params.yaml"
    empty.write_text("# nothing here\n")
    with pytest.raises(ConfigError) as info:
        load_config(empty)
    lines = str(info.value).splitlines()
    required = [name for name, field in Config.model_fields.items() if field.is_required()]
    assert {"profile", "seed", "sources", "targets", "source", "target", "pt", "iql", "task_similarity"} <= set(required)
    assert lines[0].startswith(f"{empty}: {len(required)} missing key(s)")
    assert lines[1:] == [f"  {key}: missing" for key in required]  # one line per key, all of them


def test_partial_params_file_lists_the_missing_keys(tmp_path):
    params = yaml.safe_load(QUICK_PROFILE.read_text())
    del params["pt"]["embed_dim"], params["pt"]["lr"], params["target"]["pebble"]["knn_k"], params["seed"]
    partial = tmp_path / "params.yaml"
    partial.write_text(yaml.safe_dump(params))
    with pytest.raises(ConfigError) as info:
        load_config(partial)
    lines = str(info.value).splitlines()
    assert lines[0].startswith(f"{partial}: 4 missing key(s)")
    assert sorted(lines[1:]) == ["  pt.embed_dim: missing", "  pt.lr: missing", "  seed: missing",
                                 "  target.pebble.knn_k: missing"]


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


@pytest.mark.parametrize("data, key, allowed", [
    ({"columns": [{**COLUMN, "foo": 1}]}, "columns.0.foo", "labels, reward, policy, seeds"),
    ({"runs": {"x": {"foo": 1}}}, "runs.x.foo", "labels, reward, policy, seeds, source, target"),
    ({"target": {"pebble": {"budgets": {"door-close": {"foo": 1}}}}}, "target.pebble.budgets.door-close.foo",
     "steps, max_feedback, reward_batch"),
    ({"labels": {"scripted": {"foo": 1}}}, "labels.scripted.foo", "none"),  # a method without knobs
    ({"rpt": {"lamda": 1.0}}, "rpt.lamda", "lambda, alpha, eta"),  # the YAML key, not the field name lambda_
])
def test_unknown_key_inside_lists_and_maps_lists_allowed_keys(data, key, allowed):
    assert f"{key}: unknown key (allowed here: {allowed}" in _error(data)


def test_rpt_lambda_is_spelled_as_in_yaml_only():
    params = tiny_params()
    params["rpt"]["lambda_"] = params["rpt"].pop("lambda")
    with pytest.raises(ConfigError) as info:
        parse_config(params)
    assert "rpt.lambda_: unknown key" in str(info.value) and "rpt.lambda: missing" in str(info.value)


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


def test_curriculum_segment_check_uses_the_real_first_session():
    # query_every > episodes: one session, at episode 4 + 5 = 9, sees 9 episodes of 60 - 20 + 1 = 41 windows
    curriculum = {"random_episodes": 4, "episodes": 5, "query_every": 1000, "query_window": 100}
    msg = _error({"target": {"collector": "curriculum", "num_segments": 370, "curriculum": curriculum}})
    assert "num_segments=370 needs 370 segments per session (1 sessions)" in msg and "first session's 9 episodes hold 369" in msg
    parse_config(tiny_params(target={"collector": "curriculum", "num_segments": 368, "curriculum": curriculum}))


@pytest.mark.parametrize("section", ["iql", "ipl"])
@pytest.mark.parametrize("hidden, message", [
    ([0, 256], "hidden = (0, 256): every layer width must be at least 1, got [0]"),
    ([-5], "hidden = (-5,): every layer width must be at least 1, got [-5]"),
    ([], "hidden = (): Tuple should have at least 1 item"),
])
def test_layer_widths_are_positive(section, hidden, message):
    assert f"{section}.{message}" in _error({section: {"hidden": hidden}})


@pytest.mark.parametrize("method", ["random_prior", "cpa_rank"])
def test_random_rollouts_hold_a_target_segment(method):
    msg = _error({"labels": {method: {"rollout_length": 19}}})  # the tiny target's segments are 20 steps
    assert f"labels.{method}.rollout_length = 19 is shorter than target.segment_length = 20" in msg
    parse_config(tiny_params(labels={method: {"rollout_length": 20}}))
    parse_config(tiny_params(labels={"methods": ["cpa"], method: {"rollout_length": 19}}, columns=[]))  # not labelled


@pytest.mark.parametrize("labels, message", [  # the quick profile's mixed and few_shot_oracle have 10 oracle labels
    ({"methods": ["cpa", "mixed"], "num_labels": 8}, "labels.mixed.oracle_labels = 10 exceeds labels.num_labels = 8"),
    ({"methods": ["cpa", "mixed", "few_shot_oracle"], "num_labels_by_target": {"window-open": 9}},
     "labels.mixed.oracle_labels = 10 exceeds labels.num_labels_by_target.window-open = 9"),
    ({"methods": ["cpa", "few_shot_oracle"], "num_labels": 8}, "labels.few_shot_oracle.oracle_labels = 10 exceeds labels.num_labels = 8"),
])
def test_oracle_labels_fit_in_the_label_set(labels, message):
    assert message in _error({"labels": labels, "columns": []})
    # all the set's labels may be the oracle's; a count no target uses does not matter
    parse_config(tiny_params(labels={**labels, "num_labels": 10, "num_labels_by_target": {}}, columns=[]))
    parse_config(tiny_params(labels={**labels, "num_labels": 8, "num_labels_by_target": {"window-open": 10}}, columns=[]))


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("source: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)


def test_repo_params_is_the_quick_profile(repo_root):
    # DVC needs params.yaml in full; profiles/quick.yaml is the copy `pearl profile quick` restores
    params, quick = (repo_root / "params.yaml").read_bytes(), (repo_root / "profiles" / "quick.yaml").read_bytes()
    assert params == quick, "params.yaml must equal profiles/quick.yaml byte for byte in the repository"
    assert load_config(repo_root / "params.yaml").profile == "quick"


def test_paper_profile_is_quick_merged_with_its_differences(repo_root):
    paper = parse_config(profile_params("paper", repo_root / "profiles"), origin="paper profile")
    assert paper.profile == "paper" and set(paper.sources) == {"button-press", "faucet-close", "square-mh"}
    assert (paper.pt.embed_dim, paper.pt.lr, paper.iql.steps, paper.target.collector) == (256, 1e-4, 1_000_000, "pebble")
    # sections merge (quick's other keys stay); maps keyed by names come whole from the delta
    assert paper.target.pebble.budget.reward_batch == 100 and paper.pt.num_heads == 4 and paper.iql.discount == 0.99
    assert paper.target.pebble.budgets["drawer-open"].steps == 400_000 and paper.labels.count_for("sweep-into") == 1000


def _paths(data: dict, prefix: tuple = ()):
    for key, value in data.items():
        yield (*prefix, key)
        if isinstance(value, dict):
            yield from _paths(value, (*prefix, key))


def _without(data: dict, path: tuple) -> dict:
    out = dict(data)
    if len(path) == 1:
        del out[path[0]]
    else:
        out[path[0]] = _without(out[path[0]], path[1:])
    return out


def test_paper_profile_lists_only_its_differences(repo_root):
    """Profiles do not repeat each other: dropping any key of the paper delta changes the merged params."""
    quick = yaml.safe_load((repo_root / "profiles" / "quick.yaml").read_text())
    delta = yaml.safe_load((repo_root / "profiles" / "paper.yaml").read_text())
    merged = merge_params(quick, delta)
    repeated = [".".join(p) for p in _paths(delta) if merge_params(quick, _without(delta, p)) == merged]
    assert not repeated, f"profiles/paper.yaml repeats the quick profile at {repeated}"


def test_merge_rule_sections_merge_and_name_keyed_maps_replace():
    base = tiny_params(labels={"num_labels_by_target": {"window-open": 30}})
    run = {"source": "faucet-close", "target": "window-open", "labels": "cpa", "reward": "pt", "policy": "iql", "seeds": 1}
    delta = {"pt": {"lr": 0.5}, "labels": {"num_labels_by_target": {"door-close": 7}}, "targets": ["door-close"],
             "runs": {"one": run}}
    merged = merge_params(base, delta)
    assert merged["pt"]["lr"] == 0.5 and merged["pt"]["embed_dim"] == base["pt"]["embed_dim"]
    assert merged["labels"]["num_labels_by_target"] == {"door-close": 7} and merged["targets"] == ["door-close"]
    assert list(merged["runs"]) == ["one"] and merged["labels"]["methods"] == base["labels"]["methods"]
    assert base["pt"]["lr"] != 0.5 and delta["runs"]["one"] is run  # inputs untouched


def test_profile_paper_then_quick_round_trips_params_byte_for_byte(tmp_path):
    from typer.testing import CliRunner

    from stages.cli import app

    profiles, params = tmp_path / "profiles", tmp_path / "params.yaml"
    shutil.copytree(QUICK_PROFILE.parent, profiles)
    shutil.copyfile(QUICK_PROFILE, params)  # the committed params.yaml (test above)
    before = params.read_bytes()

    def switch(name: str):
        return CliRunner().invoke(app, ["profile", name, "--params", str(params), "--profiles", str(profiles)])

    result = switch("paper")
    assert result.exit_code == 0, result.output
    assert yaml.safe_load(params.read_text()) == profile_params("paper", profiles)
    assert load_config(params).pt.embed_dim == 256 and params.read_text().startswith("# Written by `pearl profile paper`")
    result = switch("quick")
    assert result.exit_code == 0, result.output
    assert params.read_bytes() == before
    unknown = switch("huge")
    assert unknown.exit_code == 2 and "no profile 'huge'" in unknown.output and "['paper', 'quick']" in unknown.output
    (profiles / "paper.yaml").write_text("profile: paper\npt: {embed_dm: 64}\n")
    typo = switch("paper")
    assert typo.exit_code == 2 and "pt.embed_dm: unknown key" in typo.output and params.read_bytes() == before


# ---- the results table: columns x pairs, plus extra runs ------------------------------------------



def test_columns_cross_every_pair_and_skip_cross_suite_pairs():
    cfg = parse_config(tiny_params(sources=["faucet-close", "square-mh"], targets=["window-open", "lift-mh"],
                                   columns=[COLUMN, {**COLUMN, "labels": "scripted", "reward": "pt"}],
                                   ipl_columns=[{"labels": "cpa", "reward": "none", "policy": "ipl", "seeds": 1}]))
    assert list(cfg.cells()) == [
        "faucet-close-window-open-cpa-rpt", "faucet-close-window-open-scripted-pt",
        "square-mh-lift-mh-cpa-rpt", "square-mh-lift-mh-scripted-pt",
        "faucet-close-window-open-cpa-ipl", "square-mh-lift-mh-cpa-ipl"]
    cell = cfg.cells()["square-mh-lift-mh-cpa-ipl"]
    assert (cell.source, cell.target, cell.labels, cell.reward, cell.policy, cell.seeds) == ("square-mh", "lift-mh", "cpa", "none", "ipl", 1)


def test_changing_targets_needs_no_edit_of_the_cells():
    """`-S targets=[door-close]` on the quick profile: the columns follow, nothing names window-open."""
    cfg = parse_config(tiny_params(targets=["door-close"]))
    assert list(cfg.cells()) == [f"faucet-close-door-close-{m}" for m in ("scripted-pt", "similarity-pt", "cpa-pt", "cpa-rpt", "cpa_rank-rpt")]


def test_extra_runs_add_cells_and_must_not_take_a_cells_name():
    extra = {"source": "faucet-close", "target": "window-open", **COLUMN, "seeds": 5}
    cfg = parse_config(tiny_params(runs={"five-seeds": extra}))
    assert cfg.cells()["five-seeds"].seeds == 5 and len(cfg.cells()) == len(cfg.columns) + 1
    clash = _error({"runs": {"faucet-close-window-open-cpa-rpt": extra}})
    assert "runs: run 'faucet-close-window-open-cpa-rpt' is also a cell of columns" in clash
    cross = _error({"sources": ["faucet-close", "square-mh"], "runs": {"x": {**extra, "source": "square-mh"}}})
    assert "runs.x: square-mh -> window-open crosses suites" in cross


@pytest.mark.parametrize("columns, ipl_columns, message", [
    ([COLUMN, {**COLUMN, "labels": "oracle"}], [], "columns.1.labels = 'oracle' is not one of ['scripted', 'similarity', 'cpa', 'cpa_fused', 'random_prior', 'cpa_rank']"),
    ([{**COLUMN, "reward": "none", "policy": "ipl"}], [], "columns.0.policy = 'ipl': columns holds iql runs only"),
    ([COLUMN], [{**COLUMN, "policy": "ipl"}], "policy='ipl' with reward='rpt'"),
    ([COLUMN, {**COLUMN, "seeds": 3}], [], "columns.1 repeats columns.0: labels 'cpa', reward 'rpt'"),
    ([{**COLUMN, "seeds": 0}], [], "columns.0.seeds = 0"),
    ([{k: v for k, v in COLUMN.items() if k != "seeds"}], [], "columns.0.seeds: missing"),
])
def test_bad_columns_name_the_entry(columns, ipl_columns, message):
    assert message in _error({"columns": columns, "ipl_columns": ipl_columns})


def test_columns_that_render_to_one_report_column_are_reported(repo_root):
    from pipeline.report import column_for

    def namer(labels, reward, policy):  # mixed named as cpa, whatever the registry calls it
        return column_for("cpa" if labels == "mixed" else labels, reward, policy)

    cfg = parse_config(tiny_params(labels={"methods": ["scripted", "cpa", "mixed"]},
                                   columns=[COLUMN, {**COLUMN, "labels": "scripted", "reward": "pt"}, {**COLUMN, "labels": "mixed"}],
                                   ipl_columns=[{"labels": "cpa", "reward": "none", "policy": "ipl", "seeds": 1},
                                                {"labels": "mixed", "reward": "none", "policy": "ipl", "seeds": 1}]))
    assert report_column_clashes(cfg, namer) == [
        f"columns.2: labels 'mixed', reward 'rpt' gives the report column {namer('cpa', 'rpt', 'iql')!r}, as columns.0 does; drop one of them",
        f"ipl_columns.1: labels 'mixed', reward 'none' gives the report column {namer('cpa', 'none', 'ipl')!r}, as ipl_columns.0 does; "
        "drop one of them"]
    for profile in ("quick", "paper"):
        assert report_column_clashes(parse_config(profile_params(profile, repo_root / "profiles")), column_for) == []


def test_paper_profile_cells_are_table_1(repo_root):
    """The eight Meta-World pairs and square-mh -> can-mh, lift-mh, times the paper's columns."""
    cfg = parse_config(profile_params("paper", repo_root / "profiles"))
    cells = cfg.cells()
    pairs = {(c.source, c.target) for c in cells.values()}
    assert len(pairs) == 10 and ("square-mh", "lift-mh") in pairs and ("square-mh", "window-open") not in pairs
    assert sum(c.policy == "iql" for c in cells.values()) == 10 * 6 and sum(c.policy == "ipl" for c in cells.values()) == 10 * 2
    assert {"button-press-sweep-into-cpa-rpt", "square-mh-can-mh-scripted-pt_semi", "faucet-close-door-close-cpa-ipl"} <= set(cells)


@pytest.mark.parametrize("profile", ["quick", "paper"])
def test_dvc_matrix_members_carry_the_configs_cells(repo_root, tmp_path, profile):
    """dvc.yaml's reward@/policy@/evaluate@/ipl@ members write exactly the config's cells, plus
    the cross-suite members that only write "not applicable" records."""
    from dvc.repo import Repo

    shutil.copyfile(repo_root / "dvc.yaml", tmp_path / "dvc.yaml")
    params = profile_params(profile, repo_root / "profiles")
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    cfg = parse_config(params)
    Repo.init(str(tmp_path), no_scm=True)
    with Repo(str(tmp_path)) as repo:
        outs = {stage.name: [o.def_path for o in stage.outs] for stage in repo.index.stages}
    evaluated = {Path(path).stem for name, paths in outs.items() if name.startswith(("evaluate@", "ipl@")) for path in paths
                 if path.startswith("reports/eval/")}
    cross = {f"{s}-{t}-{c.labels}-{c.reward if c.policy == 'iql' else 'ipl'}" for s in cfg.sources for t in cfg.targets
             for c in (*cfg.columns, *cfg.ipl_columns) if cross_suite(s, t)}
    assert evaluated == set(cfg.cells()) | cross
    rewards = {Path(p).name for name, paths in outs.items() if name.startswith("reward@") for p in paths if p.startswith("data/")}
    assert rewards == {n for n, c in cfg.cells().items() if c.policy == "iql"} | {n for n in cross if not n.endswith("-ipl")}
