"""The labels stage on tiny real Meta-World data: every method, determinism, the copy test, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pipeline.artifacts import read_store, write_store
from pipeline.config import load_params
from stages.cli import app

SOURCE, TARGET = "faucet-close", "window-open"
runner = CliRunner()


def invoke(*args: str):
    result = runner.invoke(app, [str(a) for a in args])
    return result


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny source (M=4, H=20) and target (6 episodes of 40 steps, 40 segments of 20 steps)."""
    root = tmp_path_factory.mktemp("labels")
    params = load_params("params.yaml")
    params["source"].update(segment_length=20)
    params["target"].update(collector="scripted", episode_length=40, segment_length=20, num_segments=40)
    for method in ("random_prior", "cpa_rank"):
        params["labels"][method].update(anchor_episodes=2, rollout_length=40)
    params["target"]["scripted"].update(random_action_probs=[0.0, 0.3], episodes_per_level=2, random_episodes=2)
    params["labels"].update(num_labels=12)
    params["labels"]["mixed"].update(oracle_labels=4)
    params["labels"]["few_shot_oracle"].update(oracle_labels=4)
    params["labels"]["noisy"].update(flip_fraction=0.25)
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    for kind, task in (("source", SOURCE), ("target", TARGET)):
        result = invoke(kind, task, "--out", root / f"{kind}.zarr", "--params", root / "params.yaml")
        assert result.exit_code == 0, result.output
    return root


def run_labels(root, method, out_name, target="target.zarr", params="params.yaml", target_task=TARGET):
    return invoke("labels", SOURCE, target_task, method, "--source-store", root / "source.zarr",
                  "--target-store", root / target, "--out", root / f"{out_name}.zarr",
                  "--metrics", root / f"{out_name}.json", "--params", root / params)


@pytest.mark.parametrize("method", ["scripted", "similarity", "cpa", "cpa_fused", "noisy", "mixed", "random_prior", "cpa_rank"])
def test_every_method_writes_a_valid_label_set_and_metrics(tiny, method):
    result = run_labels(tiny, method, method)
    assert result.exit_code == 0, result.output
    store = read_store(tiny / f"{method}.zarr", "labels")
    metrics = json.loads((tiny / f"{method}.json").read_text())
    target = read_store(tiny / "target.zarr", "target")
    assert len(store["label"]) == metrics["num_labels"] == 12
    assert set(np.unique(store["label"])) <= {0.0, 0.5, 1.0}
    assert (store["first"] != store["second"]).all()
    assert store["second"].max() < len(target["segment_start"])
    assert metrics["pair"] == f"{SOURCE}->{TARGET}" and store.attrs["params"]["labels"][method] is not None
    if method == "scripted":
        assert metrics["accuracy"] == 1.0
    if method == "noisy":
        assert store["flipped"].sum() == 3
        np.testing.assert_array_equal(store["label"] != store["oracle_label"], store["flipped"] & (store["oracle_label"] != 0.5))
    if method in ("cpa", "cpa_fused", "mixed"):
        assert metrics["solver_failures"] == 0 and store["plans"].shape == (2, 4, 4)
        np.testing.assert_allclose(store["plans"].sum(axis=(1, 2)), 1.0, atol=1e-6)


def test_few_shot_oracle_keeps_exactly_the_oracle_pairs_of_the_mixed_set(tiny):
    for method in ("mixed", "few_shot_oracle"):
        assert run_labels(tiny, method, f"fs-{method}").exit_code == 0
    mixed, few = (read_store(tiny / f"fs-{m}.zarr", "labels") for m in ("mixed", "few_shot_oracle"))
    oracle = mixed["is_oracle"]
    assert len(few["label"]) == oracle.sum() == 4
    np.testing.assert_array_equal(few["first"], mixed["first"][oracle])
    np.testing.assert_array_equal(few["second"], mixed["second"][oracle])
    np.testing.assert_array_equal(few["label"], mixed["oracle_label"][oracle])
    assert json.loads((tiny / "fs-few_shot_oracle.json").read_text())["accuracy"] == 1.0


def test_few_shot_oracle_must_match_the_mixed_count(tiny):
    params = yaml.safe_load((tiny / "params.yaml").read_text())
    params["labels"]["methods"] = ["mixed", "few_shot_oracle"]
    params["labels"]["few_shot_oracle"]["oracle_labels"] = 5
    (tiny / "mismatch.yaml").write_text(yaml.safe_dump(params))
    result = run_labels(tiny, "few_shot_oracle", "mismatch", params="mismatch.yaml")
    assert result.exit_code != 0 and "mixed.oracle_labels=4" in result.output


def test_all_methods_label_the_same_pairs(tiny):
    for method in ("scripted", "cpa"):
        assert run_labels(tiny, method, f"same-{method}").exit_code == 0
    scripted, cpa = (read_store(tiny / f"same-{m}.zarr", "labels") for m in ("scripted", "cpa"))
    np.testing.assert_array_equal(scripted["first"], cpa["first"])
    np.testing.assert_array_equal(scripted["oracle_label"], cpa["oracle_label"])


def test_same_seed_gives_bit_identical_label_sets(tiny):
    for name in ("again-1", "again-2"):
        assert run_labels(tiny, "cpa_fused", name).exit_code == 0
    one, two = (read_store(tiny / f"{n}.zarr", "labels") for n in ("again-1", "again-2"))
    assert sorted(one.arrays) == sorted(two.arrays)
    for name, array in one.arrays.items():
        assert array.tobytes() == two[name].tobytes(), name


def copy_of_source_as_target(root, name, transform=None, **attrs):
    """A target store holding the source's own M trajectories as its M candidate segments."""
    src = read_store(root / "source.zarr", "source")
    count, length = src["actions"].shape[:2]
    arrays = {"observations": src["observations"].reshape(count * length, -1),
              "actions": src["actions"].reshape(count * length, -1),
              "rewards": src["rewards"].reshape(-1), "success": src["success"].reshape(-1),
              "terminals": np.zeros(count * length, bool), "timeouts": np.zeros(count * length, bool),
              "episode_id": np.repeat(np.arange(count), length), "segment_start": np.arange(count) * length}
    if transform:
        arrays = transform(arrays)
    meta = {"task": SOURCE, "segment_length": length, "obs_dim": arrays["observations"].shape[1],
            "action_dim": arrays["actions"].shape[1], "collector": "scripted", **attrs}
    write_store(root / name, "target", arrays, meta)
    return src


def test_cpa_on_a_copy_of_the_source_reproduces_the_source_labels(tiny):
    """Real source segments against themselves: the plan is the identity, the labels the source's.

    K-means is bypassed (with M = 4 it may split 3/1); each batch is the four segments, shuffled.
    """
    from pipeline.config import parse_config
    from pipeline.labels.cpa import cpa_labels
    from pipeline.labels.pairs import CPAProblemSet, PairSampler, segment_features, source_segments

    src = copy_of_source_as_target(tiny, "copy.zarr")
    cfg = parse_config(yaml.safe_load((tiny / "params.yaml").read_text()))
    segments = source_segments(src)
    features = segment_features(segments, cfg.cpa.normalise)
    sampler = PairSampler(src["is_expert"].astype(np.int64), 4, np.random.default_rng(0))
    prefs = np.zeros((4, 4))
    prefs[src["first"], src["second"]] = src["label"]
    prefs[src["second"], src["first"]] = 1.0 - src["label"]
    problems = CPAProblemSet(segments, segments, prefs, features, features, src["is_expert"].astype(np.int64), sampler)
    labels = cpa_labels(problems, 18, cfg.cpa)  # three shuffled batches of the same four segments
    expected = prefs[labels.first, labels.second]
    assert set(expected.tolist()) == {0.0, 1.0}  # both labels present: min-max normalisation is meaningful
    for plan, segs in zip(labels.extra["plans"], labels.extra["batch_segments"]):
        np.testing.assert_array_equal(plan.argmax(axis=0), segs)  # segment k is matched to source k
    np.testing.assert_array_equal(labels.label, expected)
    assert labels.oracle_label.tolist() == labels.label.tolist()


def test_different_action_dimensions_are_an_error(tiny):
    def drop_action_dim(arrays):
        return {**arrays, "actions": arrays["actions"][:, :3]}

    copy_of_source_as_target(tiny, "narrow.zarr", drop_action_dim)
    result = run_labels(tiny, "cpa", "narrow", target="narrow.zarr", target_task=SOURCE)
    assert result.exit_code == 2
    assert "action_dim differs" in result.output


def test_segment_length_mismatch_is_an_error(tiny):
    def half_segments(arrays):
        return {**arrays, "segment_start": arrays["segment_start"][:2]}

    copy_of_source_as_target(tiny, "short.zarr", half_segments, segment_length=10)
    result = run_labels(tiny, "scripted", "short", target="short.zarr", target_task=SOURCE)
    assert result.exit_code == 2
    assert "segment_length differs" in result.output


def test_identical_target_segments_leave_a_cluster_empty(tiny):
    def identical(arrays):
        return {**arrays, "segment_start": np.zeros(4, dtype=np.int64)}

    copy_of_source_as_target(tiny, "same.zarr", identical)
    with pytest.warns(Warning):  # sklearn: fewer distinct points than clusters
        result = run_labels(tiny, "cpa", "same", target="same.zarr", target_task=SOURCE)
    assert result.exit_code == 2
    assert "cluster" in result.output
