"""Source and scripted target collectors on the real simulator with tiny budgets."""

from __future__ import annotations

import numpy as np

from pipeline.artifacts import read_store, write_store
from pipeline.collect.scripted import RANDOM_LEVEL, collect_scripted, valid_segment_starts
from pipeline.collect.source import collect_source
from pipeline.labels.teacher import pair_labels
from tests.conftest import tiny_config


def test_label_convention_second_preferred():
    np.testing.assert_array_equal(pair_labels(np.array([1.0, 5.0, 2.0]), np.array([3.0, 1.0, 2.0])), [1.0, 0.0, 0.5])


def test_source_store(tmp_cfg_source):
    arrays, attrs = tmp_cfg_source
    m, h = 4, 20
    assert arrays["observations"].shape == (m, h, 39) and arrays["actions"].shape == (m, h, 4)
    assert arrays["is_expert"].tolist() == [True, True, False, False]
    np.testing.assert_allclose(arrays["returns"], arrays["rewards"].sum(1), rtol=1e-5)
    assert len(arrays["first"]) == m * (m - 1) // 2 and np.all(arrays["first"] < arrays["second"])
    r = arrays["returns"]
    np.testing.assert_array_equal(arrays["label"], pair_labels(r[arrays["first"]], r[arrays["second"]]))
    assert r[:2].min() > r[2:].max(), "experts should out-earn random trajectories"
    assert np.all(arrays["observations"][..., 36:39] == 0)


def test_source_round_trip_and_determinism(tmp_path, tmp_cfg_source):
    arrays, attrs = tmp_cfg_source
    again, _ = collect_source("faucet-close", tiny_config().source, seed=0)
    for name in arrays:
        np.testing.assert_array_equal(arrays[name], again[name])
    path = write_store(tmp_path / "s.zarr", "source", arrays, attrs)
    np.testing.assert_array_equal(read_store(path, "source")["label"], arrays["label"])


def test_scripted_target_is_graded_and_deterministic():
    cfg = tiny_config(target={"episode_length": 150})
    arrays, attrs = collect_scripted("drawer-open", cfg.target, seed=1)
    n = len(arrays["actions"])
    assert n == 3 * 150 and set(arrays["quality_level"].tolist()) == {0, 1, RANDOM_LEVEL}
    assert arrays["timeouts"].sum() == 3 and not arrays["terminals"].any()
    levels = {lvl["level"]: lvl for lvl in attrs["levels"]}
    assert levels[0]["mean_return"] > levels[RANDOM_LEVEL]["mean_return"]
    assert levels[0]["success_rate"] == 1.0 and levels[RANDOM_LEVEL]["success_rate"] == 0.0
    starts, h = arrays["segment_start"], cfg.target.segment_length
    assert len(starts) == cfg.target.num_segments
    assert np.all(arrays["episode_id"][starts] == arrays["episode_id"][starts + h - 1])
    again, _ = collect_scripted("drawer-open", cfg.target, seed=1)
    for name in arrays:
        np.testing.assert_array_equal(arrays[name], again[name])
    other, _ = collect_scripted("drawer-open", cfg.target, seed=2)
    assert not np.array_equal(other["observations"], arrays["observations"])


def test_segments_never_cross_episodes():
    episode_id = np.repeat([0, 1, 2], [5, 3, 6])
    assert valid_segment_starts(episode_id, 4).tolist() == [0, 1, 8, 9, 10]


def test_curriculum_competence_ramps_then_plateaus():
    from pipeline.collect.curriculum import competence_schedule

    curriculum = tiny_config().target.curriculum
    linear = competence_schedule(curriculum.model_copy(update={"episodes": 5, "ramp_fraction": 1.0}))
    np.testing.assert_allclose(linear, np.linspace(curriculum.start_competence, curriculum.final_competence, 5))
    half = competence_schedule(curriculum.model_copy(update={"episodes": 6, "start_competence": 0.0,
                                                             "final_competence": 0.9, "ramp_fraction": 0.5}))
    np.testing.assert_allclose(half, [0.0, 0.45, 0.9, 0.9, 0.9, 0.9])


def test_curriculum_target_grows_and_queries_recent_episodes(tmp_path):
    """Random episodes first, then competence rising to the expert; queried segments come from the
    last query_window episodes of each session and never cross episodes."""
    from pipeline.collect.curriculum import RANDOM_LEVEL as CURRICULUM_RANDOM, collect_curriculum, competence_schedule

    cfg = tiny_config(target={"collector": "curriculum", "num_segments": 24, "curriculum": {
        "random_episodes": 1, "episodes": 4, "query_every": 2, "query_window": 2, "ramp_fraction": 1.0}}).target
    np.testing.assert_allclose(competence_schedule(cfg.curriculum), [0.0, 1 / 3, 2 / 3, 1.0])
    arrays, attrs = collect_curriculum("window-open", cfg, seed=0)
    assert attrs["collector"] == "curriculum" and attrs["num_episodes"] == 5
    levels = arrays["quality_level"][np.r_[0, np.flatnonzero(np.diff(arrays["episode_id"])) + 1]]
    assert levels.tolist() == [CURRICULUM_RANDOM, 0, 1, 2, 3]
    starts = arrays["segment_start"]
    assert len(starts) == 24
    assert np.isin(starts, valid_segment_starts(arrays["episode_id"], cfg.segment_length)).all()
    first_session = starts[:12]  # sessions after expert episodes 2 and 4: episodes [1, 3) then [3, 5)
    assert set(arrays["episode_id"][first_session]) <= {1, 2}
    assert set(arrays["episode_id"][starts[12:]]) <= {3, 4}
    again, _ = collect_curriculum("window-open", cfg, seed=0)
    np.testing.assert_array_equal(again["segment_start"], starts)
    read_store(write_store(tmp_path / "t.zarr", "target", arrays, attrs), "target")
