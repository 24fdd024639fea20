"""docs/extending.md's worked example of a new label method, built for real in a copy of the repo:
the files it touches are the ones the doc counts, and `pearl labels` runs the new method."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.test_dvc_deps import dvc_stages, import_closure, uncovered_modules
from tests.test_dvc_foundation import copy_repo, run
from tests.test_e2e import tiny_profile

TOY_MODULE = '''"""A toy label method: the scripted oracle, every label inverted when labels.toy.invert is true."""

from pipeline.labels.methods import scripted_method


def toy_labels(problems, cfg, count):
    labels = scripted_method(problems, cfg, count)
    if cfg.labels.toy.invert:
        labels.label = 1.0 - labels.label
    return labels
'''

TOY_PARAMS_MODEL = '''

class ToyConfig(Section):
    """toy: the inverted oracle (docs/extending.md's example)."""

    invert: bool = Field(description="invert every scripted label")
'''

TOY_ENTRY = '''    LabelMethod("toy", "pipeline.labels.toy:toy_labels", "baseline", "Toy", "the inverted oracle", ToyConfig),
)}'''

# the files the doc's example edits by hand; `pearl profile quick` then rewrites params.yaml
EXAMPLE_FILES = {"pipeline/labels/toy.py", "pipeline/labels/registry.py", "profiles/quick.yaml"}


def add_toy_method(repo) -> None:
    (repo / "pipeline/labels/toy.py").write_text(TOY_MODULE)
    registry = repo / "pipeline/labels/registry.py"
    text = registry.read_text()
    anchor = "\n\nMETHODS: dict[str, LabelMethod]"
    assert anchor in text and text.count("\n)}") == 1
    text = text.replace(anchor, TOY_PARAMS_MODEL + anchor).replace("\n)}", "\n" + TOY_ENTRY)
    registry.write_text(text)
    quick = repo / "profiles/quick.yaml"
    lines = quick.read_text().splitlines(keepends=True)
    at = next(i for i, line in enumerate(lines) if line.startswith("  cpa_rank:"))  # a group under labels:
    quick.write_text("".join(lines[:at] + ["  toy: {invert: true}   # docs/extending.md's example\n"] + lines[at:]))


def changed_files(repo) -> set[str]:
    status = run(["git", "status", "--porcelain", "--untracked-files=all"], repo)
    return {line[3:] for line in status.splitlines() if line.strip()}


@pytest.mark.slow
def test_a_new_label_method_touches_three_files_and_runs(repo_root, tmp_path):
    repo = copy_repo(repo_root, tmp_path / "repo")
    add_toy_method(repo)
    env = {**os.environ, "PYTHONPATH": str(repo), "OMP_NUM_THREADS": "1"}  # the copy's code, not the checkout's

    def pearl(*args: str) -> str:
        command = [sys.executable, "-c", "import sys; from stages.cli import app; sys.argv[0] = 'pearl'; app()", *args]
        done = subprocess.run(command, cwd=repo, env=env, capture_output=True, text=True)
        assert done.returncode == 0, f"pearl {' '.join(args)}:\n{done.stdout}\n{done.stderr}"
        return done.stdout

    pearl("profile", "quick")
    assert changed_files(repo) == EXAMPLE_FILES | {"params.yaml"}
    # dvc.yaml needs no edit: the labels stage's deps cover the new module, and no other stage runs it
    assert "pipeline/labels/toy.py" in import_closure("labels", repo)
    assert "pipeline/labels/toy.py" not in import_closure("reward", repo)
    assert not uncovered_modules(dvc_stages((repo / "dvc.yaml").read_text()), repo)
    tiny_profile(repo / "params.yaml")  # small stores for the run below (not part of the example)
    pearl("validate", "--out", "data/params.ok")
    pearl("source", "faucet-close", "--out", "data/source/faucet-close.zarr")
    pearl("target", "window-open", "--out", "data/target/window-open.zarr", "--curve", "reports/pebble/window-open.tsv")
    pearl("labels", "faucet-close", "window-open", "toy", "--source-store", "data/source/faucet-close.zarr",
          "--target-store", "data/target/window-open.zarr", "--out", "data/labels/toy.zarr", "--metrics", "reports/labels/toy.json")
    metrics = json.loads((repo / "reports/labels/toy.json").read_text())
    assert metrics["num_labels"] == 12 and metrics["accuracy"] < 0.2  # the oracle, inverted


# docs/extending.md's worked example of a new reward model: a PT head trained by a hinge loss
TOY_REWARD_MODULE = '''"""A toy reward model: PT's head trained by a hinge loss on the score margin (docs/extending.md)."""

import torch


def hinge_pair_loss(ens, batches, pairs, groups, training):
    size = pairs.shape[1]
    segments = torch.cat([batches.first[pairs], batches.second[pairs]], dim=1)
    score = ens(*batches.segments(segments), dropout=batches.dropout_gens)["score"]
    sign = 2 * batches.label[pairs] - 1  # +1: second preferred, -1: first, 0: a tie
    hinge = torch.relu(1 - sign * (score[:, size:] - score[:, :size])).mean(-1)
    return {"loss": hinge}
'''

TOY_REWARD_ENTRY = '''    RewardModel("pt_hinge", "pt", "pipeline.reward.toy:hinge_pair_loss", (), "PT, hinge loss on the score margin"),
)}'''

# trains the toy kind on tiny synthetic segments whose reward is the first observation coordinate
TRAIN_TOY = '''
import json
import numpy as np
from pipeline.labels.teacher import pair_labels
from pipeline.reward import registry
from pipeline.reward.train import PreferenceData, train_ensemble
from tests.conftest import tiny_config

rng = np.random.default_rng(0)
obs = rng.normal(size=(40, 8, 3)).astype(np.float32)
act = rng.normal(size=(40, 8, 2)).astype(np.float32)
ret = obs[..., 0].sum(-1)
first = rng.integers(0, 40, 80)
second = (first + rng.integers(1, 40, 80)) % 40
label = pair_labels(ret[first], ret[second])
cfg = tiny_config(pt={"embed_dim": 16, "num_heads": 2, "pref_attn_dim": 8, "batch_size": 16, "epochs": 6, "eval_every": 1,
                      "lr": 3e-3, "dropout": 0.0, "holdout_fraction": 0.2})
result = train_ensemble(PreferenceData(obs, act, ret, first, second, label, label), "pt_hinge", cfg.pt, cfg.rpt, cfg.pt_semi,
                        seeds=[0, 1], progress=False)
print(json.dumps({"kinds": list(registry.names()), "head": result.ensemble.arch.head,
                  "loss": [float(np.mean(h["loss"])) for h in result.history]}))
'''

REWARD_EXAMPLE_FILES = {"pipeline/reward/toy.py", "pipeline/reward/registry.py"}


def add_toy_reward_model(repo) -> None:
    (repo / "pipeline/reward/toy.py").write_text(TOY_REWARD_MODULE)
    registry = repo / "pipeline/reward/registry.py"
    text = registry.read_text()
    assert text.count("\n)}") == 1
    registry.write_text(text.replace("\n)}", "\n" + TOY_REWARD_ENTRY))


def test_a_new_reward_model_touches_two_files_and_trains(repo_root, tmp_path):
    repo = copy_repo(repo_root, tmp_path / "repo")
    add_toy_reward_model(repo)
    assert changed_files(repo) == REWARD_EXAMPLE_FILES
    # dvc.yaml needs no edit: the reward stages list the whole pipeline/reward folder
    assert not uncovered_modules(dvc_stages((repo / "dvc.yaml").read_text()), repo)
    env = {**os.environ, "PYTHONPATH": str(repo), "OMP_NUM_THREADS": "1"}  # the copy's code, not the checkout's
    done = subprocess.run([sys.executable, "-c", TRAIN_TOY], cwd=repo, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.splitlines()[-1])
    assert out["kinds"][-1] == "pt_hinge" and out["head"] == "pt"
    assert out["loss"][-1] < 0.8 * out["loss"][0], out["loss"]  # the hinge loss trains the head
