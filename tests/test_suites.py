"""Task suites behind one interface (issue 16, part 1): the registry, the suites' lazy imports, and a
new suite that works after editing only its own module and the registry (docs/extending.md)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.artifacts import read_store, write_store
from pipeline.config import ConfigError
from pipeline.envs import make_env
from pipeline.envs.metaworld import MetaWorldEnv, ScriptedExpert
from pipeline.suites import (BUILT_IN, UnknownTaskError, check_task, cross_suite, register, suite_for, suites,
                             unregister)
from pipeline.suites.collect import collect_source, collect_target
from pipeline.suites.metaworld import METAWORLD, MetaWorldSuite
from pipeline.suites.robomimic import ROBOMIMIC
from tests.conftest import tiny_config
from tests.test_dvc_deps import dvc_stages, import_closure, stage_deps, subcommands, uncovered_modules
from tests.test_dvc_foundation import copy_repo, run
from tests.test_e2e import tiny_profile

REPO = Path(__file__).resolve().parents[1]


def test_every_task_belongs_to_exactly_one_suite():
    assert suites() == BUILT_IN == (ROBOMIMIC, METAWORLD)
    for suite in suites():
        assert suite.tasks(), suite
        for task in suite.tasks():
            assert [s for s in suites() if s.owns(task)] == [suite], task
            assert suite_for(task) is suite and check_task(task) == task
    assert len(METAWORLD.tasks()) == 50 and len(ROBOMIMIC.tasks()) == 6
    assert cross_suite("square-mh", "window-open") and not cross_suite("square-mh", "lift-mh")


def test_an_unknown_task_is_named_with_every_suites_tasks():
    with pytest.raises(UnknownTaskError) as err:
        suite_for("window-opne")
    message = str(err.value)
    assert message.startswith("unknown task 'window-opne'; Robomimic tasks: lift-mh, lift-ph")
    assert "; Meta-World tasks: " in message and "window-open" in message
    with pytest.raises(ConfigError, match=r"targets = \(.*\): unknown task 'window-opne'; Robomimic tasks"):
        tiny_config(targets=["window-open", "window-opne"])


def test_register_refuses_a_repeated_name_or_task():
    with pytest.raises(ValueError, match="a suite named 'metaworld' is already registered"):
        register(MetaWorldSuite())
    with pytest.raises(ValueError, match="repeats tasks of suite 'robomimic': can-mh"):
        register(ToySuite({"can-mh": "reach"}))
    assert suites() == BUILT_IN


def test_no_module_outside_the_suites_branches_on_a_suite():
    """Stages, config, evaluation and video ask the suite; only pipeline/suites knows which suite is which."""
    pattern = re.compile(r"is_robomimic_task|endswith\(\(?\"-mh\"")
    hits = [path.relative_to(REPO).as_posix() for folder in ("pipeline", "stages") for path in (REPO / folder).rglob("*.py")
            if pattern.search(path.read_text())]
    assert not [h for h in hits if not h.startswith("pipeline/suites/")], hits


@pytest.mark.parametrize("tasks, absent", [
    (("faucet-close", "window-open"), "robosuite"),  # a Meta-World-only run never imports robosuite
    (("square-mh", "lift-mh"), "metaworld"),  # a Robomimic-only run never imports metaworld
])
def test_suites_keep_each_simulator_lazy(tasks, absent):
    source, target = tasks
    code = f"""
import sys
from tests.conftest import tiny_config
from pipeline.suites import suite_for
import pipeline.evaluate, pipeline.video, pipeline.suites.collect, stages.source, stages.target, stages.labels
cfg = tiny_config(sources=["{source}"], targets=["{target}"])
cfg.iql.for_task("{target}"), suite_for("{source}").target_collector(cfg)
assert "{absent}" not in sys.modules, "{absent} imported"
"""
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_suites_import_no_torch():
    code = "import sys, pipeline.suites, pipeline.suites.collect, pipeline.config; assert 'torch' not in sys.modules"
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


# ------------------------------------------------------------------ a new suite (docs/extending.md)


class ToySuite(MetaWorldSuite):
    """Meta-World tasks under their own names: env, expert and collectors are Meta-World's."""

    name, title = "toy", "Toy"

    def __init__(self, names: dict[str, str]):
        self.names = names  # toy task -> Meta-World task

    def tasks(self) -> tuple[str, ...]:
        return tuple(self.names)

    def make_env(self, task: str, seed: int, max_steps: int) -> MetaWorldEnv:
        return MetaWorldEnv(self.names[task], seed=seed, max_steps=max_steps)

    def expert(self, task: str) -> ScriptedExpert:
        return ScriptedExpert(self.names[task])


@pytest.fixture
def toy():
    suite = register(ToySuite({"toy-reach": "reach", "toy-push": "push"}))
    yield suite
    unregister(suite)


def test_a_registered_suite_validates_builds_envs_and_collects(toy, tmp_path):
    """The worked example's claim: its module and the registry are all a new suite edits."""
    assert suite_for("toy-push") is toy and cross_suite("toy-push", "window-open")
    cfg = tiny_config(sources=["toy-push"], targets=["toy-reach"])
    assert list(cfg.cells())[0] == "toy-push-toy-reach-scripted-pt" and cfg.iql.for_task("toy-reach") is cfg.iql
    both = tiny_config(sources=["toy-push", "faucet-close"], targets=["toy-reach"])
    assert {c.source for c in both.cells().values()} == {"toy-push"}  # no cell crosses suites
    with pytest.raises(ConfigError, match=r"faucet-close -> toy-reach crosses suites \(Meta-World vs Toy\)"):
        tiny_config(sources=["faucet-close"], targets=["toy-reach"],
                    runs={"x": {"source": "faucet-close", "target": "toy-reach", "labels": "cpa", "reward": "pt",
                                "policy": "iql", "seeds": 1}})

    env = make_env("toy-reach", seed=0, max_steps=5)
    assert env.reset().shape == (39,) and env.step(np.zeros(4)).obs.shape == (39,)
    env.close()

    arrays, attrs = collect_source("toy-push", cfg)
    source = read_store(write_store(tmp_path / "source.zarr", "source", arrays, attrs), "source")
    assert source.attrs["task"] == "toy-push" and source["observations"].shape == (4, 20, 39)
    same, _ = collect_source("push", cfg)  # Meta-World's collector and expert, on the toy's env
    for name in ("observations", "actions", "returns", "label"):
        np.testing.assert_array_equal(source[name], same[name])
    arrays, attrs = collect_target("toy-reach", cfg, tmp_path / "target.zarr", tmp_path)
    target = read_store(write_store(tmp_path / "target.zarr", "target", arrays, attrs), "target")
    assert target.attrs["collector"] == "curriculum" and target["segment_start"].shape == (30,)


def worked_example() -> tuple[str, str, str]:
    """docs/extending.md's example as the doc shows it: the new module, the registry's two lines."""
    section = (REPO / "docs/extending.md").read_text().split("### Worked example", 1)[1]
    blocks = [textwrap.dedent(b) for b in re.findall(r"```python\n(.*?)```", section, flags=re.S)[:2]]
    module, registration = blocks[0], blocks[1].strip().splitlines()
    assert len(registration) == 2 and registration[1].startswith("BUILT_IN")
    return module, *registration


@pytest.mark.slow
def test_the_worked_example_touches_two_files_and_runs(tmp_path):
    repo = copy_repo(REPO, tmp_path / "repo")
    module, import_line, built_in_line = worked_example()
    (repo / "pipeline/suites/reach_push.py").write_text(module)
    registry = repo / "pipeline/suites/__init__.py"
    text = registry.read_text()
    anchor, old = "from pipeline.suites.robomimic import ROBOMIMIC\n", "BUILT_IN: tuple[Suite, ...] = (ROBOMIMIC, METAWORLD)"
    assert text.count(anchor) == text.count(old) == 1
    registry.write_text(text.replace(anchor, anchor + import_line + "\n").replace(old, built_in_line))
    status = run(["git", "status", "--porcelain", "--untracked-files=all"], repo)
    assert {line[3:] for line in status.splitlines() if line.strip()} == {"pipeline/suites/reach_push.py",
                                                                           "pipeline/suites/__init__.py"}
    assert "pipeline/suites/reach_push.py" in import_closure("reward", repo)  # through config validation
    assert not uncovered_modules(dvc_stages((repo / "dvc.yaml").read_text()), repo)  # no dvc.yaml edit

    params = repo / "params.yaml"  # the run below, not part of the example: the new tasks, tiny budgets
    tiny_profile(params)
    values = yaml.safe_load(params.read_text())
    values.update(sources=["rp-push"], targets=["rp-reach"])
    params.write_text(yaml.safe_dump(values, sort_keys=False))
    env = {**os.environ, "PYTHONPATH": str(repo), "OMP_NUM_THREADS": "1"}  # the copy's code, not the checkout's

    def pearl(*args: str) -> str:
        command = [sys.executable, "-c", "import sys; from stages.cli import app; sys.argv[0] = 'pearl'; app()", *args]
        done = subprocess.run(command, cwd=repo, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, f"pearl {' '.join(args)}:\n{done.stdout}\n{done.stderr}"
        return done.stdout

    pearl("validate", "--out", "data/params.ok")
    pearl("source", "rp-push", "--out", "data/source/rp-push.zarr")
    pearl("target", "rp-reach", "--out", "data/target/rp-reach.zarr", "--curve", "reports/pebble/rp-reach.tsv")
    pearl("labels", "rp-push", "rp-reach", "cpa", "--source-store", "data/source/rp-push.zarr",
          "--target-store", "data/target/rp-reach.zarr", "--out", "data/labels/x.zarr", "--metrics", "reports/labels/x.json")
    assert read_store(repo / "data/target/rp-reach.zarr", "target").attrs["task"] == "rp-reach"
    assert json.loads((repo / "reports/labels/x.json").read_text())["num_labels"] == 12


def test_every_stage_covers_new_suite_modules_without_a_dvc_edit():
    """A stage that imports the registry lists the whole pipeline/suites folder, so a new suite module
    there needs no dvc.yaml edit (its collectors, if new, go in source and target: test_dvc_deps.py)."""
    for name, stage in dvc_stages((REPO / "dvc.yaml").read_text()).items():
        closure = set().union(*(import_closure(args[0]) for args in subcommands(stage.get("do", stage)["cmd"])))
        if "pipeline/suites/__init__.py" in closure:
            assert "pipeline/suites" in stage_deps(stage), name
