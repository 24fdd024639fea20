"""Task-similarity measures (paper App. F.1) on tiny real Meta-World / Robomimic stores, and the stage."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pipeline import task_similarity as sim
from pipeline.artifacts import read_store
from pipeline.config import load_config, load_params
from stages.cli import app

REPO = Path(__file__).resolve().parents[1]
SOURCE, TARGETS = "faucet-close", ("window-open", "drawer-open")


def pearl(*args) -> str:
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, f"pearl {' '.join(map(str, args))} failed:\n{result.output}\n{result.exception!r}"
    return result.output


def write_params(path: Path, sources, targets, **updates) -> Path:
    p = load_params(REPO / "params.yaml")
    p.update(sources=list(sources), targets=list(targets), runs={}, ipl_runs={}, device="cpu")
    p["source"].update(segment_length=20)
    p["target"].update(episode_length=60, segment_length=20, num_segments=30)
    p["target"]["scripted"].update(random_action_probs=[0.0, 0.3], episodes_per_level=2, random_episodes=2)
    p["labels"].update(num_labels=12)
    p["task_similarity"].update(max_transitions=400, rbm={**p["task_similarity"]["rbm"], "steps": 150},
                           vae={**p["task_similarity"]["vae"], "steps": 150}, **updates)
    path.write_text(yaml.safe_dump(p, sort_keys=False))
    load_config(path)
    return path


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """faucet-close source (M=4, H=20), window-open and drawer-open targets (6 episodes of 60 steps),
    and the CPA label metrics of faucet-close -> window-open only."""
    root = tmp_path_factory.mktemp("similarity")
    params = write_params(root / "params.yaml", [SOURCE], TARGETS)
    pearl("source", SOURCE, "--out", root / "source" / f"{SOURCE}.zarr", "--params", params)
    for target in TARGETS:
        pearl("target", target, "--out", root / "target" / f"{target}.zarr", "--params", params)
    pearl("labels", SOURCE, TARGETS[0], "cpa", "--source-store", root / "source" / f"{SOURCE}.zarr",
          "--target-store", root / "target" / f"{TARGETS[0]}.zarr", "--out", root / "labels.zarr",
          "--metrics", root / "labels" / f"{SOURCE}-{TARGETS[0]}-cpa.json", "--params", params)
    return root


def target_data(stores, task=TARGETS[0]) -> sim.TaskData:
    return sim.target_task_data(read_store(stores / "target" / f"{task}.zarr", "target"))


def test_transitions_never_cross_episode_or_trajectory_boundaries(stores):
    store = read_store(stores / "target" / f"{TARGETS[0]}.zarr", "target")
    data = sim.target_task_data(store)
    d, a = data.obs_dim, data.action_dim
    episodes = len(np.unique(store["episode_id"]))
    assert len(data.transitions) == len(store["actions"]) - episodes
    np.testing.assert_array_equal(data.transitions[0, d + a:], store["observations"][1])
    source = sim.source_task_data(read_store(stores / "source" / f"{SOURCE}.zarr", "source"))
    assert source.transitions.shape == (4 * 19, 2 * d + a) and source.steps.shape == (4 * 20, d + a)


def test_rbm_reconstructs_held_out_task_data_better_than_uniform_noise(stores):
    cfg = load_config(stores / "params.yaml").task_similarity
    data = target_data(stores)  # 354 real transitions: train the RBM on them as a "source"
    model = sim.fit_source_rbm(data, cfg, seed=0)
    lo, hi = data.transitions.min(0), data.transitions.max(0)
    noise = np.random.default_rng(0).uniform(lo, hi, size=(500, len(lo)))
    noise_data = sim.TaskData("noise", noise, noise[:, : data.obs_dim + data.action_dim], data.obs_dim, data.action_dim)
    on_noise = sim.reconstruction_measures(model, noise_data, cfg, seed=0)
    assert model.heldout_errors.mean() < 0.5 * on_noise["reconstruction_error"]
    assert 0.5 < on_noise["jsd"] <= 1.0


def test_jensen_shannon_distance_is_zero_for_identical_inputs_and_in_unit_interval():
    rng = np.random.default_rng(0)
    a, b = rng.lognormal(0, 1, 1000), rng.lognormal(0.5, 1, 1000)
    assert sim.jensen_shannon_distance(a, a, 30) == 0.0
    assert 0.05 < sim.jensen_shannon_distance(a, b, 30) < 1.0
    assert sim.jensen_shannon_distance(a, a * 1e6, 30) == pytest.approx(1.0)  # disjoint supports
    assert sim.jensen_shannon_distance(np.ones(5), np.ones(7), 30) == 0.0


def test_vae_latent_distance_is_near_zero_within_a_task_and_grows_for_a_shifted_copy(stores):
    cfg = load_config(stores / "params.yaml").task_similarity
    store = read_store(stores / "target" / f"{TARGETS[0]}.zarr", "target")
    data = sim.target_task_data(store)
    vae = sim.fit_task_vae(data, cfg, seed=0)
    steps = data.steps
    half = np.random.default_rng(0).permutation(len(steps))[: len(steps) // 2]
    other = np.setdiff1d(np.arange(len(steps)), half)
    assert sim.latent_distance(vae, steps, steps) == 0.0
    within = sim.latent_distance(vae, steps[half], steps[other])  # two random halves of one task
    shifted = [sim.latent_distance(vae, steps, steps + k * vae.standardise.std) for k in (0.5, 1.0, 2.0)]
    assert within < 0.5 * shifted[0] and shifted[0] < shifted[1] < shifted[2], (within, shifted)


def test_pearson_matches_numpy_and_is_not_available_for_fewer_than_three_pairs():
    x, y = [0.87, 0.78, 0.766, 0.695], [2.19, 2.66, 2.54, 2.52]
    assert sim.pearson(x, y) == pytest.approx(np.corrcoef(x, y)[0, 1], abs=1e-12)
    assert sim.pearson(x[:2], y[:2]) == "n/a (needs >= 3 pairs)"
    assert sim.pearson(x, [1.0] * 4) == "n/a (a constant column)"
    rows = [{"cpa_accuracy": a, **{m: b for m in sim.MEASURES}} for a, b in zip(x, y)] + [
        {"cpa_accuracy": None, **{m: 9.0 for m in sim.MEASURES}}]
    corr = sim.correlations(rows)
    assert corr["latent_distance"] == pytest.approx(np.corrcoef(x, y)[0, 1]) and corr["latent_distance_pairs"] == 4


def run_stage(root: Path, name: str, params: Path) -> tuple[dict, str]:
    out, md = root / f"{name}.json", root / f"{name}.md"
    pearl("task-similarity", "--stores-dir", root, "--labels-dir", root / "labels", "--out", out, "--markdown", md,
          "--params", params)
    return json.loads(out.read_text()), md.read_text()


def test_stage_writes_report_and_is_deterministic(stores):
    first, md = run_stage(stores, "run-1", stores / "params.yaml")
    second, md2 = run_stage(stores, "run-2", stores / "params.yaml")
    assert first == second and md == md2
    rows = {r["target"]: r for r in first["pairs"]}
    assert set(rows) == set(TARGETS) and all(r["applicable"] for r in rows.values())
    for row in rows.values():
        assert row["reconstruction_error"] > 0 and 0 <= row["jsd"] <= 1 and row["latent_distance"] >= 0
        assert row["paper"]["latent_distance"] == sim.PAPER_TABLE[row["pair"]]["latent_distance"]
    accuracy = json.loads((stores / "labels" / f"{SOURCE}-{TARGETS[0]}-cpa.json").read_text())["accuracy"]
    assert rows[TARGETS[0]]["cpa_accuracy"] == accuracy
    assert rows[TARGETS[1]]["cpa_accuracy"] is None and "not found" in rows[TARGETS[1]]["cpa_accuracy_note"]
    assert first["pearson"]["latent_distance"] == "n/a (needs >= 3 pairs)"
    assert "| faucet-close | window-open |" in md and "n/a (needs >= 3 pairs)" in md


def test_stage_numbers_change_with_the_seed(stores):
    params = load_params(stores / "params.yaml")
    params["seed"] = 1
    (stores / "seed1.yaml").write_text(yaml.safe_dump(params))
    base, _ = run_stage(stores, "seed0", stores / "params.yaml")
    other, _ = run_stage(stores, "seed1", stores / "seed1.yaml")
    assert base["pairs"][0]["reconstruction_error"] != other["pairs"][0]["reconstruction_error"]


@pytest.mark.slow
def test_pairs_with_different_observation_dims_are_not_applicable(tmp_path, monkeypatch, repo_root):
    """Real tiny Robomimic stores: square-mh (53-dim obs) -> lift-mh (49): no RBM/VAE spans both."""
    from tests.test_robomimic_e2e import tiny_robomimic_params

    params = tiny_robomimic_params(repo_root, tmp_path / "params.yaml")
    monkeypatch.chdir(tmp_path)  # the scripted_mh collector writes data/robomimic/<task>.hdf5 under the cwd
    pearl("source", "square-mh", "--out", tmp_path / "source" / "square-mh.zarr", "--params", params)
    pearl("target", "lift-mh", "--out", tmp_path / "target" / "lift-mh.zarr", "--params", params)
    report, md = run_stage(tmp_path, "rm", params)
    (row,) = report["pairs"]
    assert row["applicable"] is False
    assert row["reason"] == "not applicable (observation dims differ: 53 vs 49)"
    assert row["latent_distance"] == row["reason"] and row["cpa_accuracy"] is None
    assert "observation dims differ" in md
