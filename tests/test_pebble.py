"""PEBBLE target collection on real Meta-World window-open with a tiny budget: store schema, label
schedule, held-out reward accuracy, learning curve, kill-and-resume, disagreement queries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from scipy.stats import binomtest
from typer.testing import CliRunner

from pipeline.artifacts import read_store
from pipeline.collect.pebble import PebbleRun, checkpoint_dir, collect_pebble, knn_distance, RunningStd
from pipeline.collect.pebble_curve import CURVE_COLUMNS
from pipeline.collect.pebble_reward import disagreement
from pipeline.config import ConfigError, load_params, parse_config
from pipeline.profiles import merge_params
from pipeline.labels.teacher import pair_labels
from stages.cli import app

TASK = "window-open"
EPISODE, SEGMENT, STEPS = 200, 25, 1600
# sessions at steps 600 (uniform, first), 800, 1000, 1200 of 20 pairs each; 80 labels in all
SCHEDULE = {"seed_steps": 200, "unsup_steps": 400, "num_interact": 200}
EXPECTED_SESSIONS, EXPECTED_LABELS = [600, 800, 1000, 1200], 80


def tiny_params(**pebble) -> dict:
    """The repository's params with the pebble collector at a budget of ~30 s on 2 CPU cores.
    Uniform queries here: disagreement picks the pairs the ensemble finds hardest, which biases
    the held-out accuracy this test checks downwards (that path is tested separately below)."""
    params = load_params(Path(__file__).parents[1] / "params.yaml")
    return merge_params(params, {
        "target": {"collector": "pebble", "episode_length": EPISODE, "segment_length": SEGMENT, "pebble": {
            "budget": {"steps": STEPS, "max_feedback": EXPECTED_LABELS, "reward_batch": 20}, **SCHEDULE,
            "sampling": "uniform", "reward_epochs": 50, "eval_every": 800, "eval_episodes": 2,
            "checkpoint_every": 800, **pebble}},
        "sac": {"batch_size": 64},  # networks stay 3 x 256 as in the paper
    })


@pytest.fixture(scope="module")
def pebble_run(tmp_path_factory) -> dict:
    """One run through the `pearl target` stage, as DVC calls it."""
    root = tmp_path_factory.mktemp("pebble")
    (root / "params.yaml").write_text(yaml.safe_dump(tiny_params()))
    out, curve = root / "data/target/window-open.zarr", root / "reports/pebble/window-open.tsv"
    result = CliRunner().invoke(app, ["target", TASK, "--out", str(out), "--curve", str(curve), "--params", str(root / "params.yaml")])
    assert result.exit_code == 0, result.output
    return {"root": root, "store": read_store(out, "target"), "curve": curve, "out": out}


@pytest.mark.slow
def test_store_has_the_target_schema_and_the_feedback_buffer(pebble_run):
    store = pebble_run["store"]
    assert store.attrs["collector"] == "pebble" and store.attrs["task"] == TASK
    assert store.attrs["params"]["sac"]["batch_size"] == 64
    n = len(store["actions"])
    assert n == STEPS and store["observations"].shape == (n, 39) and store["actions"].shape == (n, 4)
    assert np.array_equal(store["episode_id"], np.repeat(np.arange(STEPS // EPISODE), EPISODE))
    assert np.flatnonzero(store["timeouts"]).tolist() == list(range(EPISODE - 1, STEPS, EPISODE))
    assert not store["terminals"].any() and np.abs(store["actions"]).max() <= 1.0
    assert store["rewards"].std() > 0  # ground-truth Meta-World rewards, not the learned ones

    starts, length = store["segment_start"], store.attrs["segment_length"]
    assert length == SEGMENT
    ids = store["episode_id"]
    assert np.array_equal(ids[starts], ids[starts + length - 1]), "a queried segment crosses an episode"
    first, second = starts[store["query_first"]], starts[store["query_second"]]
    returns = lambda s: store["rewards"][s[:, None] + np.arange(length)].sum(1)  # noqa: E731
    assert np.array_equal(store["query_label"], pair_labels(returns(first), returns(second)))
    assert not checkpoint_dir(pebble_run["out"]).exists(), "the checkpoint outlived a successful run"


@pytest.mark.slow
def test_label_count_follows_the_schedule(pebble_run):
    attrs = pebble_run["store"].attrs
    sessions = attrs["feedback_sessions"]
    assert [s["step"] for s in sessions] == EXPECTED_SESSIONS
    assert [s["sampling"] for s in sessions] == ["uniform"] * 4
    assert len(pebble_run["store"]["query_label"]) == attrs["labels"] == EXPECTED_LABELS
    assert [s["labels"] for s in sessions] == [20, 40, 60, 80]
    # one update per step after seed_steps; at the end of pre-training the 100 reset_updates replace it
    assert attrs["sac_updates"] == STEPS - SCHEDULE["seed_steps"] - 1 + 100


@pytest.mark.slow
def test_reward_ensemble_beats_chance_on_held_out_queries(pebble_run):
    """Every session after the first scores the ensemble on its new pairs before training on them."""
    held_out = [s for s in pebble_run["store"].attrs["feedback_sessions"] if s["heldout_accuracy"] is not None]
    assert len(held_out) == 3
    correct = sum(round(s["heldout_accuracy"] * s["queried"]) for s in held_out)
    total = sum(s["queried"] for s in held_out)
    p_value = binomtest(correct, total, 0.5, alternative="greater").pvalue
    assert p_value < 0.01, f"held-out accuracy {correct}/{total} is not better than chance (p={p_value:.3f})"


@pytest.mark.slow
def test_learning_curve_is_written_for_dvc_plots(pebble_run):
    lines = pebble_run["curve"].read_text().splitlines()
    assert tuple(lines[0].split("\t")) == CURVE_COLUMNS
    rows = [dict(zip(CURVE_COLUMNS, line.split("\t"))) for line in lines[1:]]
    assert [int(r["step"]) for r in rows] == [800, 1600]
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in rows)
    assert [int(r["labels"]) for r in rows] == [40, 80]
    assert 0.0 <= float(rows[-1]["reward_accuracy"]) <= 1.0


class Killed(Exception):
    """Stands in for SIGKILL / Ctrl-C right after the first checkpoint."""


@pytest.mark.slow
def test_a_killed_run_resumes_from_its_checkpoint_and_reaches_the_same_store(pebble_run, tmp_path, capsys):
    cfg = parse_config(tiny_params())
    out = tmp_path / "window-open.zarr"

    def kill(step: int) -> None:
        raise Killed(step)

    with pytest.raises(Killed) as killed:
        collect_pebble(TASK, cfg, out, on_checkpoint=kill)
    assert killed.value.args[0] == 800 and (checkpoint_dir(out) / "state.pt").is_file()
    capsys.readouterr()
    arrays, attrs = collect_pebble(TASK, cfg, out)
    assert "from the checkpoint at step 800" in capsys.readouterr().out
    reference = pebble_run["store"]
    assert sorted(arrays) == sorted(reference.arrays)
    for name, array in arrays.items():
        assert np.array_equal(array, reference[name]), f"{name} differs after resuming"
    assert attrs["feedback_sessions"] == reference.attrs["feedback_sessions"]


def test_a_checkpoint_of_other_params_is_ignored(tmp_path):
    """Resuming must never mix runs: another seed starts afresh."""
    cfg = parse_config({**tiny_params(), "seed": 1})
    run = PebbleRun(TASK, cfg)
    run.save(checkpoint_dir(tmp_path / "x.zarr"))
    assert PebbleRun(TASK, cfg).try_resume(checkpoint_dir(tmp_path / "x.zarr"))
    assert not PebbleRun(TASK, parse_config(tiny_params())).try_resume(checkpoint_dir(tmp_path / "x.zarr"))


def test_disagreement_queries_are_the_most_uncertain_candidates():
    cfg = parse_config(tiny_params(sampling="disagreement", large_batch=10))
    run = PebbleRun(TASK, cfg)
    obs = run.env.reset()
    for _ in range(2 * EPISODE):
        action = run.rng.uniform(-1, 1, 4)
        step = run.env.step(action)
        run.buffer.add(obs, action, step.reward, step.success, step.obs, step.truncated, run.episode)
        obs = step.obs
        if step.truncated:
            run.episode += 1
            obs = run.env.reset()
    state = run.rng.bit_generator.state
    first, second = run.query(5, uniform=False)
    run.rng.bit_generator.state = state  # replay the candidate draw
    starts = run.candidate_starts()
    cand1, cand2 = run.rng.choice(starts, 50), run.rng.choice(starts, 50)
    std = disagreement(run.reward.prob_second(run.buffer.segments(cand1, SEGMENT), run.buffer.segments(cand2, SEGMENT)))
    top = np.argsort(-std)[:5]
    assert np.array_equal(first, cand1[top]) and np.array_equal(second, cand2[top])
    assert std[top].min() >= np.sort(std)[-5]


def test_knn_distance_and_running_std_match_numpy():
    rng = np.random.default_rng(0)
    reference = rng.normal(size=(300, 5)).astype(np.float32)
    points = reference[:40]
    brute = np.sort(np.linalg.norm(points[:, None] - reference[None], axis=-1), axis=1)[:, 3]  # k=3, self at 0
    got = knn_distance(torch.as_tensor(points), torch.as_tensor(reference), k=3, chunk=64).numpy()
    np.testing.assert_allclose(got, brute, rtol=1e-4, atol=1e-4)
    stats, chunks = RunningStd(), [rng.normal(2.0, 3.0, size=100) for _ in range(5)]
    for chunk in chunks:
        stats.update(torch.as_tensor(chunk))
    assert abs(stats.std - np.concatenate(chunks).std()) < 1e-2


def test_budget_without_feedback_steps_is_a_config_error():
    params = tiny_params()
    params["target"]["pebble"]["budget"]["steps"] = 600
    with pytest.raises(ConfigError, match="target.pebble"):
        parse_config(params)
    params = tiny_params()
    params["target"]["pebble"]["budgets"] = {"window-opne": {"steps": 5000, "max_feedback": 10, "reward_batch": 5}}
    with pytest.raises(ConfigError, match="window-opne"):
        parse_config(params)
    params = tiny_params(seed_steps=10, unsup_steps=10)
    with pytest.raises(ConfigError, match="target.segment_length"):
        PebbleRun(TASK, parse_config(params))
