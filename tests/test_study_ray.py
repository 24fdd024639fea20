"""Studies on a Ray cluster (`pearl study queue --executor ray`, pipeline/executors.py).

The first tests run one experiment's task body (`run_experiment`, no Ray) on a toy DVC project:
real git, real `dvc exp run` / `dvc exp push`. The slow ones start a real two-node Ray cluster on
loopback (`ray start --head` plus one worker node, 1 CPU each, as separate processes) and run the
cheapest 2-point study of the tiny profile through the CLI: a normal run, Ctrl-C on the driver,
and a worker process SIGKILLed in the middle of a stage; and two toy experiments of which one fails.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import psutil
import pytest
import yaml
from dvc.utils.hydra import apply_overrides

from pipeline.config import load_config, load_params
from pipeline.executors import (CLONE_PREFIX, Experiment, Origin, exp_ref, pull_experiment, remote_rev, run_experiment,
                                uncommitted_changes)
from pipeline.profiles import profile_params
from pipeline.studies import experiments_from_exp_show, pair_sweep
from tests.test_dvc_foundation import BIN, copy_repo
from tests.test_e2e import tiny_profile

STUDY = "cost-function"  # 2 points (euclidean, cosine), one RPT+CPA cell each: the cheapest 2-point study
STUDY_EXPERIMENTS = {"cost-function-euclidean", "cost-function-cosine"}
GIT_ID = ["-c", "user.email=t@t", "-c", "user.name=t"]


def _env(extra: dict | None = None) -> dict:
    return {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", **(extra or {})}


def sh(cmd: list[str], cwd: Path, env: dict | None = None, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env or _env(), capture_output=True, text=True)
    assert not check or proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc


def exp_refs(repo: Path) -> list[str]:
    listed = sh(["git", "for-each-ref", "--format=%(refname)", "refs/exps"], repo).stdout.split()
    return sorted(ref for ref in listed if not ref.startswith("refs/exps/exec/"))


# ------------------------------------------------------------------ the task body on a toy project

TOY_STAGE = """import json, sys, yaml
x = yaml.safe_load(open("params.yaml"))["x"]
if x < 0:
    sys.exit(f"x must be >= 0, got {x}")
open("out.txt", "w").write(str(x))
json.dump({"double": 2 * x}, open("m.json", "w"))
"""
TOY_DVC_YAML = {"stages": {"double": {"cmd": "python stage.py", "deps": ["stage.py"], "params": ["x"],
                                      "outs": ["out.txt"], "metrics": [{"m.json": {"cache": False}}]}}}


def toy_repo(path: Path, dvc_remote: Path | None = None) -> tuple[Path, str]:
    """A committed DVC project with one stage (out.txt cached, m.json a git-tracked metric); (path, HEAD)."""
    path.mkdir(parents=True)
    sh(["git", "init", "-q"], path)
    sh(["dvc", "init", "-q"], path)
    (path / "params.yaml").write_text("x: 1\n")
    (path / "stage.py").write_text(TOY_STAGE)
    (path / "dvc.yaml").write_text(yaml.safe_dump(TOY_DVC_YAML))
    if dvc_remote:
        sh(["dvc", "remote", "add", "-d", "store", str(dvc_remote)], path)
    sh(["git", *GIT_ID, "add", "-A"], path)
    sh(["git", *GIT_ID, "commit", "-qm", "toy"], path)
    return path, sh(["git", "rev-parse", "HEAD"], path).stdout.strip()


def shown(repo: Path) -> dict[str, dict]:
    return experiments_from_exp_show(json.loads(sh(["dvc", "exp", "show", "--json"], repo).stdout))


def test_an_experiment_runs_in_a_fresh_clone_and_reaches_the_origin_once(tmp_path):
    driver, commit = toy_repo(tmp_path / "driver")
    work = tmp_path / "work"
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = work / f"{CLONE_PREFIX}x-five-{commit[:10]}-{dead.pid}-left"  # an earlier attempt whose worker died
    stale.mkdir(parents=True)
    origin = Origin(str(driver), commit, cache_dir=str(driver / ".dvc" / "cache"), work_dir=str(work))

    first = run_experiment(origin, Experiment("x-five", ("x=5",)))
    assert first.status == "done", first.log_tail
    again = run_experiment(origin, Experiment("x-five", ("x=5",)))  # a retry after the push: nothing new
    assert again.status == "exists" and again.rev == first.rev
    assert exp_refs(driver) == [exp_ref(commit, "x-five")]
    assert not list(work.iterdir()), "clones (the stale one too) must be removed"

    exp = shown(driver)["x-five"]
    assert exp["params"]["x"] == 5 and exp["metrics"]["m.json"]["double"] == 10
    assert (driver / "params.yaml").read_text() == "x: 1\n" and not (driver / "m.json").exists()
    sh(["dvc", "exp", "apply", "x-five"], driver)  # its cached output is in the shared cache
    assert (driver / "out.txt").read_text() == "5"


def test_a_failing_experiment_reports_its_log_and_pushes_nothing(tmp_path):
    driver, commit = toy_repo(tmp_path / "driver")
    origin = Origin(str(driver), commit, cache_dir=str(driver / ".dvc" / "cache"), work_dir=str(tmp_path / "work"))
    outcome = run_experiment(origin, Experiment("x-negative", ("x=-1",)))
    assert outcome.status == "failed" and "x must be >= 0, got -1" in outcome.log_tail
    assert "FAILED" in outcome.line() and "x must be >= 0" in outcome.line()
    assert exp_refs(driver) == [] and not list((tmp_path / "work").iterdir())

    missing = run_experiment(Origin(str(driver), "0" * 40, work_dir=str(tmp_path / "work")), Experiment("e", ()))
    assert missing.status == "failed" and "is not in" in missing.log_tail


def test_through_a_shared_git_remote_and_a_dvc_remote(tmp_path):
    """The multi-node set-up without a shared file system: workers clone a shared git remote, push
    the experiment there and its outputs to the DVC remote; the driver pulls both."""
    store = tmp_path / "dvc-store"
    driver, commit = toy_repo(tmp_path / "driver", dvc_remote=store)
    shared = tmp_path / "shared.git"
    sh(["git", "init", "-q", "--bare", str(shared)], tmp_path)
    sh(["git", "push", "-q", str(shared), "HEAD:refs/heads/main"], driver)

    origin = Origin(str(shared), commit, dvc_remote="store", work_dir=str(tmp_path / "work"))
    outcome = run_experiment(origin, Experiment("x-seven", ("x=7",)))
    assert outcome.status == "done", outcome.log_tail
    assert remote_rev(str(shared), exp_ref(commit, "x-seven")) == outcome.rev
    assert exp_refs(driver) == [] and any(store.rglob("*")), "the output goes to the DVC remote, not the driver"

    pull_experiment(str(shared), "x-seven", "store", driver)
    assert shown(driver)["x-seven"]["metrics"]["m.json"]["double"] == 14
    sh(["dvc", "exp", "apply", "x-seven"], driver)
    assert (driver / "out.txt").read_text() == "7"


# ------------------------------------------------------------------ the CLI without a cluster

def tiny_repo(repo_root: Path, path: Path) -> Path:
    repo = copy_repo(repo_root, path)
    tiny_profile(repo / "params.yaml", compile_iql=False)
    sh(["git", *GIT_ID, "commit", "-qam", "tiny profile"], repo)
    return repo


def test_ray_refuses_uncommitted_inputs_and_a_cluster_that_is_not_there(repo_root, tmp_path):
    repo = tiny_repo(repo_root, tmp_path / "repo")
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["seed"] += 1
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    proc = sh(["pearl", "study", "queue", STUDY, "--executor", "ray", "--address", "127.0.0.1:9"], repo, check=False)
    assert proc.returncode == 2 and "uncommitted changes to params.yaml" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    (repo / "README.md").write_text("edited\n")  # no stage reads it: not in the way
    read, others = uncommitted_changes(repo)
    assert "params.yaml" in read and "README.md" in others and "README.md" not in read

    sh(["git", "checkout", "-q", "params.yaml"], repo)  # now nothing is in the way but the address
    proc = sh(["pearl", "study", "queue", STUDY, "--executor", "ray", "--address", f"127.0.0.1:{free_port()}"], repo, check=False)
    assert proc.returncode == 2 and "no Ray cluster answers there" in proc.stderr, proc.stderr
    assert "README.md" in proc.stderr  # noted, not refused


def test_the_paper_sweep_is_one_experiment_per_paper_pair(repo_root):
    current, paper = load_params(repo_root / "profiles" / "quick.yaml"), profile_params("paper", repo_root / "profiles")
    sweep = dict(pair_sweep(current, paper, "paper"))
    metaworld = {f"paper-{s}-{t}" for s in ("button-press", "faucet-close")
                 for t in ("window-open", "door-close", "drawer-open", "sweep-into")}
    assert set(sweep) == metaworld | {"paper-square-mh-can-mh", "paper-square-mh-lift-mh"}
    with tempfile.TemporaryDirectory() as tmp:
        for name, overrides in sweep.items():
            copy = Path(tmp) / "params.yaml"
            shutil.copyfile(repo_root / "profiles" / "quick.yaml", copy)
            apply_overrides(str(copy), overrides)
            cfg, written = load_config(copy), yaml.safe_load(copy.read_text())
            source, target = cfg.sources[0], cfg.targets[0]
            assert name == f"paper-{source}-{target}" and len(cfg.sources) == len(cfg.targets) == 1
            assert {k: v for k, v in written.items() if k not in ("sources", "targets", "labels")} == \
                   {k: v for k, v in paper.items() if k not in ("sources", "targets", "labels")}
            assert cfg.labels.num_labels_by_target == {target: paper["labels"]["num_labels_by_target"][target]}
            assert len(cfg.cells()) == len(paper["columns"]) + len(paper["ipl_columns"])  # that pair's columns

    dry = sh(["pearl", "study", "sweep", "paper", "--executor", "ray", "--dry-run"], repo_root).stdout.splitlines()
    assert len(dry) == 10 and all(line.startswith("ray task (") and "dvc exp run --name paper-" in line for line in dry)


# ------------------------------------------------------------------ a real Ray cluster on loopback

def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    def __init__(self, root: Path):
        self.root, self.port = root, free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.work = root / "work"  # the workers' TMPDIR: their clones
        self.work.mkdir()
        self.env = _env({"RAY_AUTH_TOKEN": secrets.token_hex(16), "TMPDIR": str(self.work), "OMP_NUM_THREADS": "1",
                         # the raylet kills what a dead worker left running (its dvc and the stage)
                         "RAY_kill_child_processes_on_worker_exit_with_raylet_subreaper": "true"})

    def start(self) -> None:
        node = ["--num-cpus", "1", "--object-store-memory", "100000000", "--node-ip-address", "127.0.0.1",
                "--disable-usage-stats"]
        sh(["ray", "start", "--head", "--port", str(self.port), "--temp-dir", str(self.root / "ray"),
            "--include-dashboard=false", *node], self.root, self.env)
        sh(["ray", "start", "--address", self.address, *node], self.root, self.env)

    def processes(self) -> list[psutil.Process]:
        """This cluster's processes (their command lines name its temp dir) and their descendants.
        Not `ray stop`: it stops every Ray node of this user on the machine."""
        mine = str(self.root / "ray")
        roots = [p for p in psutil.process_iter(["cmdline"]) if any(mine in arg for arg in p.info["cmdline"] or [])]
        found = {p.pid: p for p in roots}
        for p in roots:
            try:
                found.update({c.pid: c for c in p.children(recursive=True)})
            except psutil.NoSuchProcess:
                pass
        return list(found.values())

    def stop(self) -> None:
        """What `ray stop --force` does (SIGKILL), to this cluster's processes only."""
        procs = self.processes()
        for p in procs:
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass
        psutil.wait_procs(procs, timeout=5)

    def experiment_tasks(self) -> dict[psutil.Process, list[psutil.Process]]:
        """Ray worker processes running an experiment -> their running `dvc` and `pearl` descendants."""
        tasks = {}
        for proc in self.processes():
            if not cmdline(proc)[:1] or not cmdline(proc)[0].startswith("ray::"):
                continue
            try:
                children = proc.children(recursive=True)
            except psutil.NoSuchProcess:
                continue
            kids = [c for c in children if {"dvc", "pearl"} & {Path(a).name for a in cmdline(c)[:2]}]
            if kids:
                tasks[proc] = kids
        return tasks


def cmdline(proc: psutil.Process) -> list[str]:
    try:
        return proc.cmdline()
    except (psutil.NoSuchProcess, psutil.ZombieProcess):
        return []


@pytest.fixture(scope="module")
def cluster():
    root = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))  # short: Ray's unix socket paths must fit 107 bytes
    ray_cluster = Cluster(root)
    try:
        ray_cluster.start()
        yield ray_cluster
    finally:
        ray_cluster.stop()
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module", autouse=True)
def interruptible():
    """A shell without job control (CI scripts, `nohup ... &`) starts background jobs with SIGINT
    ignored, and every child inherits that: the driver would never see Ctrl-C and the Ray workers
    never see ray.cancel's interrupt. A handler in this process is reset to the default in every
    child it starts (`ray start`, the driver), as a terminal's Ctrl-C finds them."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


def queue_on(cluster: Cluster, repo: Path, *options: str) -> subprocess.Popen:
    return subprocess.Popen(["pearl", "study", "queue", STUDY, "--executor", "ray", "--address", cluster.address, *options],
                            cwd=repo, env=cluster.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_for(condition, timeout: float, what: str, driver: subprocess.Popen):
    deadline = time.time() + timeout
    while time.time() < deadline:
        found = condition()
        if found:
            return found
        if driver.poll() is not None:
            raise AssertionError(f"the driver exited ({driver.returncode}) before {what}:\n{driver.stdout.read()}")
        time.sleep(0.5)
    driver.kill()
    raise AssertionError(f"no {what} after {timeout} s; the driver said:\n{driver.stdout.read()}")


def all_gone(procs: list[psutil.Process], timeout: float) -> bool:
    _, alive = psutil.wait_procs(procs, timeout=timeout)
    return not alive


def assert_study_recorded(repo: Path) -> None:
    """Both experiments in `dvc exp show` with their metrics, one ref each, the workspace untouched."""
    experiments = shown(repo)
    assert STUDY_EXPERIMENTS <= set(experiments)
    for name in STUDY_EXPERIMENTS:
        metrics = experiments[name]["metrics"]
        assert 0.0 <= metrics["reports/eval/faucet-close-window-open-cpa-rpt.json"]["success_mean"] <= 1.0
        assert metrics["reports/labels/faucet-close-window-open-cpa.json"]["accuracy"] is not None
    assert experiments["cost-function-cosine"]["params"]["cpa"]["cost"] == "cosine"
    assert [ref.rsplit("/", 1)[1] for ref in exp_refs(repo)] == sorted(STUDY_EXPERIMENTS)  # no partial, no duplicate
    assert yaml.safe_load((repo / "params.yaml").read_text())["cpa"]["cost"] == "euclidean"


@pytest.fixture(scope="module")
def study_repo(tmp_path_factory):
    from tests.conftest import REPO

    return tiny_repo(REPO, tmp_path_factory.mktemp("ray-study") / "repo")


@pytest.mark.slow
def test_ctrl_c_on_the_driver_cancels_the_running_experiments(cluster, study_repo):
    driver = queue_on(cluster, study_repo)
    try:
        running = wait_for(lambda: (t := cluster.experiment_tasks()) and len(t) == 2 and t, 180, "2 running experiments", driver)
        driver.send_signal(signal.SIGINT)  # what Ctrl-C sends to the driver's process group
        # the driver waits up to CANCEL_GRACE_S for the cancelled tasks; a loaded machine needs slack
        out, _ = driver.communicate(timeout=180)
    finally:
        driver.kill()
    assert driver.returncode == 130, out
    assert "interrupted: cancelled 2 experiment(s)" in out
    assert all_gone([p for kids in running.values() for p in kids], timeout=15), "dvc/stage processes left running"
    assert exp_refs(study_repo) == [] and not list(cluster.work.glob(f"{CLONE_PREFIX}*"))


@pytest.mark.slow
def test_a_failing_experiment_on_the_cluster_is_reported_and_the_other_finishes(cluster, tmp_path, monkeypatch):
    from pipeline.executors import run_on_ray

    driver, commit = toy_repo(tmp_path / "driver")
    monkeypatch.setenv("RAY_AUTH_TOKEN", cluster.env["RAY_AUTH_TOKEN"])
    origin = Origin(str(driver), commit, cache_dir=str(driver / ".dvc" / "cache"))
    said: list[str] = []
    outcomes = run_on_ray([Experiment("x-negative", ("x=-1",)), Experiment("x-three", ("x=3",))], origin,
                          cluster.address, said.append)
    status = {o.name: o.status for o in outcomes}
    assert status == {"x-negative": "failed", "x-three": "done"}, said
    assert any("x-negative: FAILED" in line and "x must be >= 0, got -1" in line for line in said), said
    assert exp_refs(driver) == [exp_ref(commit, "x-three")]


@pytest.mark.slow
def test_a_study_on_a_two_node_ray_cluster_then_show_report_and_diff(cluster, study_repo):
    proc = subprocess.run(["pearl", "study", "queue", STUDY, "--executor", "ray", "--address", cluster.address],
                          cwd=study_repo, env=cluster.env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "2 experiment(s) done, 0 failed" in proc.stdout
    assert_study_recorded(study_repo)

    sh(["pearl", "study", "report", STUDY], study_repo)
    table = (study_repo / "reports/studies/cost-function.md").read_text()
    assert "cosine" in table and "euclidean" in table and "not run" not in table
    diff = json.loads(sh(["dvc", "metrics", "diff", "cost-function-euclidean", "cost-function-cosine", "--json"],
                         study_repo).stdout)
    assert diff["reports/labels/faucet-close-window-open-cpa.json"]

    again = sh(["pearl", "study", "queue", STUDY, "--executor", "ray", "--address", cluster.address], study_repo, cluster.env)
    assert again.stdout.count("exists already, skipped") == 2


@pytest.mark.slow
def test_a_worker_killed_in_the_middle_of_an_experiment_is_retried(cluster, study_repo):
    # 1 seed instead of 2: new reward, policy and evaluation stages (the datasets and label sets come
    # from the run cache when the test above has run); --replace removes that test's experiments
    repo = study_repo
    driver = queue_on(cluster, repo, "--replace", "--seeds", "1")
    try:
        def mid_stage():  # a worker whose experiment has reached a pipeline stage (`pearl <stage>`)
            for worker, kids in cluster.experiment_tasks().items():
                if any(Path(arg).name == "pearl" for k in kids for arg in cmdline(k)[1:2]):
                    return worker, kids
            return None
        worker, kids = wait_for(mid_stage, 180, "an experiment in a pipeline stage", driver)
        worker.send_signal(signal.SIGKILL)
        out, _ = driver.communicate(timeout=900)
    finally:
        driver.kill()
    assert driver.returncode == 0, out
    assert "2 experiment(s) done, 0 failed" in out
    assert all_gone(kids, timeout=30), "the killed worker's dvc/stage processes kept running"
    assert_study_recorded(repo)
    assert all(exp["params"]["runs"]["faucet-close-window-open-cpa-rpt"]["seeds"] == 1
               for name, exp in shown(repo).items() if name in STUDY_EXPERIMENTS)
    left = [str(f.relative_to(cluster.work)) for f in cluster.work.glob(f"{CLONE_PREFIX}*/**/*")][:10]
    assert not list(cluster.work.glob(f"{CLONE_PREFIX}*")), f"the killed attempt's clone was not removed: {left}"
