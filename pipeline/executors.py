"""Run DVC experiments as Ray tasks: one `dvc exp run` per task, in a fresh clone at the queued commit.

The driver (``pearl study queue --executor ray``) submits one task per experiment. A task clones
the origin repo (the driver's repository, or a shared git remote) at the commit the study was
queued from, points the clone at the shared DVC cache (or pulls through a DVC remote), runs
``dvc exp run --name NAME -S ...`` there and, only when that succeeded, pushes the experiment's ref
(``refs/exps/<commit>/<name>``) to the origin with ``dvc exp push``. So DVC stays the record:
``dvc exp show``, ``dvc metrics diff`` and ``pearl study report`` read the refs as they read the
refs of ``dvc queue``.

Faults: a task whose worker process or node dies is retried by Ray (``max_retries``). Every
attempt starts in a new clone and pushes nothing before its end, and an attempt that finds the
ref at the origin already stops there, so a retried experiment never leaves a partial or a
second ref. A failing ``dvc exp run`` is an outcome, not an exception (Ray does not retry it): the
driver prints its log tail and the other tasks go on. Ctrl-C on the driver cancels the tasks
(``ray.cancel``); a running task then stops its ``dvc`` process group and removes its clone.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

LOG_TAIL_LINES = 40
CANCEL_GRACE_S = 30  # how long the driver waits for cancelled tasks to stop their dvc processes
CLONE_PREFIX = "pearl-exp-"


@dataclass(frozen=True)
class Experiment:
    """One experiment of a study: its name, its ``-S`` overrides and the resources its task asks for."""

    name: str
    overrides: tuple[str, ...]
    cpus: float = 1.0
    gpus: float | None = 0.0  # None: one if the cluster has GPUs, else none

    def describe(self) -> str:
        return f"{self.cpus:g} CPU, {'1 GPU if the cluster has one' if self.gpus is None else f'{self.gpus:g} GPU'}"


@dataclass(frozen=True)
class Origin:
    """Where every worker gets the code and where it sends the experiment back."""

    git_remote: str  # a path or URL that every node reaches: the driver's repo, or a shared remote
    commit: str  # the commit the study was queued from (the experiments' baseline)
    cache_dir: str | None = None  # a DVC cache that every node shares at this path
    dvc_remote: str | None = None  # else a DVC remote of the committed .dvc/config: pull before, push after
    work_dir: str | None = None  # where a node makes its temporary clones (default: its temp dir)


@dataclass(frozen=True)
class Outcome:
    name: str
    status: str  # "done", "exists" (an earlier attempt or run pushed it) or "failed"
    seconds: float = 0.0
    rev: str = ""
    node: str = ""
    log_tail: str = ""

    def line(self) -> str:
        where = f" on {self.node}" if self.node else ""
        if self.status == "failed":
            tail = "\n".join("    " + line for line in self.log_tail.splitlines())
            return f"{self.name}: FAILED after {self.seconds:.0f} s{where}; the end of its log:\n{tail}"
        if self.status == "exists":
            return f"{self.name}: exists already at the origin ({self.rev[:7]}), not run again"
        return f"{self.name}: done in {self.seconds:.0f} s{where} (experiment commit {self.rev[:7]})"


def exp_ref(commit: str, name: str) -> str:
    """The git ref DVC keeps an experiment under: refs/exps/<baseline[:2]>/<baseline[2:]>/<name>."""
    return f"refs/exps/{commit[:2]}/{commit[2:]}/{name}"


def _env() -> dict[str, str]:
    """This Python's environment, with its scripts (dvc, pearl) first on PATH."""
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}


def _git(*args: str, cwd: str | Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=cwd, env=_env(), capture_output=True, text=True)


def remote_rev(git_remote: str, ref: str) -> str:
    """The commit ``ref`` points to at ``git_remote``, or "" when it has no such ref."""
    listed = _git("ls-remote", git_remote, ref)
    if listed.returncode != 0:
        raise RuntimeError(f"git ls-remote {git_remote}: {listed.stderr.strip()}")
    return listed.stdout.split()[0] if listed.stdout.strip() else ""


def _tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    text = path.read_text(errors="replace") if path.is_file() else ""
    return "\n".join(text.rstrip().splitlines()[-lines:])


def _stop_group(proc: subprocess.Popen) -> None:
    """SIGTERM the process group (dvc and the stage it runs), then SIGKILL what is left of it."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        os.killpg(proc.pid, signal.SIGKILL)  # a stage that outlived dvc's exit is still in the group
    except ProcessLookupError:
        return


def run_logged(cmd: list[str], cwd: Path, log: Path) -> int:
    """Run ``cmd`` in its own process group with its output appended to ``log``; its exit code.

    An interrupt (``ray.cancel`` raises KeyboardInterrupt in the task) stops the whole group
    first, so no stage keeps running without its task.
    """
    with open(log, "ab") as out:
        out.write(f"$ {' '.join(cmd)}\n".encode())
        out.flush()
        proc = subprocess.Popen(cmd, cwd=cwd, env=_env(), stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            while True:  # short waits: an interrupt is raised between two of them, never lost in a long wait
                try:
                    return proc.wait(timeout=0.5)
                except subprocess.TimeoutExpired:
                    continue
        except BaseException:
            _stop_group(proc)
            raise


def _pid_alive(pid: int) -> bool:
    """Whether ``pid`` runs; a zombie (a killed worker its raylet has not reaped yet) does not."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def remove_stale_clones(work_dir: Path, prefix: str) -> None:
    """Clones of earlier attempts of this experiment on this node whose worker process is gone."""
    for path in work_dir.glob(f"{prefix}*"):
        pid = path.name[len(prefix):].split("-")[0]
        if pid.isdigit() and not _pid_alive(int(pid)):
            remove_tree(path)


def _clone(origin: Origin, scratch: Path, log: Path) -> Path | str:
    """A clone of the origin at the queued commit, using the shared cache; or why there is none."""
    repo = scratch / "repo"
    checkout = [(["git", "clone", "--quiet", "--no-checkout", origin.git_remote, str(repo)], scratch),
                (["git", "checkout", "--quiet", "--detach", origin.commit], repo)]
    configure = []
    if origin.cache_dir:
        configure.append(["dvc", "cache", "dir", "--local", origin.cache_dir])
    if origin.dvc_remote:  # `dvc exp run --pull` pulls from the default remote
        configure.append(["dvc", "remote", "default", "--local", origin.dvc_remote])
    failed = _first_failure(checkout, log)
    if failed:
        missing = failed[1] == "checkout"
        return (f"commit {origin.commit[:7]} is not in {origin.git_remote}: push it there first" if missing
                else f"{' '.join(failed[:3])} failed")
    quiet_dvc(repo)  # before the first dvc command
    failed = _first_failure([(cmd, repo) for cmd in configure], log)
    return f"{' '.join(failed[:3])} failed" if failed else repo


def _first_failure(steps: list[tuple[list[str], Path]], log: Path) -> list[str] | None:
    """Run the commands in order until one fails; that one, or None."""
    return next((cmd for cmd, cwd in steps if run_logged(cmd, cwd, log) != 0), None)


def quiet_dvc(repo: Path) -> None:
    """No update check or analytics in the clone: dvc runs both as detached daemons that write into
    .dvc/tmp after dvc has exited, so they could recreate a clone while it is being removed."""
    if (repo / ".dvc").is_dir():
        (repo / ".dvc" / "config.local").write_text("[core]\n    check_update = false\n    analytics = false\n")


def remove_tree(path: Path, tries: int = 5) -> None:
    """rmtree that tries again when a late writer (a process of a killed attempt) refills the tree."""
    for _ in range(tries):
        shutil.rmtree(path, ignore_errors=True)
        if not path.exists():
            return
        time.sleep(0.2)


def _sigchld_ignored() -> bool:
    """Whether this process ignores SIGCHLD, as the kernel sees it (Python's signal table does not
    know of a handler set from C); Linux only, else False."""
    try:
        status = Path("/proc/self/status").read_text()
    except OSError:
        return False
    ignored = next((line.split()[1] for line in status.splitlines() if line.startswith("SigIgn:")), "0")
    return bool(int(ignored, 16) >> (signal.SIGCHLD - 1) & 1)


@contextmanager
def child_exit_codes() -> Iterator[None]:
    """Ray's workers ignore SIGCHLD, so the kernel reaps their children and Python reads every exit
    status as 0 (a failed `dvc exp run` would pass): restore the default while the task runs."""
    ignored = _sigchld_ignored()
    if ignored:
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    try:
        yield
    finally:
        if ignored:
            signal.signal(signal.SIGCHLD, signal.SIG_IGN)


def run_experiment(origin: Origin, exp: Experiment) -> Outcome:
    """The body of one Ray task (a plain function: it also runs without Ray)."""
    with child_exit_codes():
        return _run_experiment(origin, exp)


def _run_experiment(origin: Origin, exp: Experiment) -> Outcome:
    start, node = time.monotonic(), socket.gethostname()
    ref = exp_ref(origin.commit, exp.name)
    pushed = remote_rev(origin.git_remote, ref)
    if pushed:  # an earlier attempt pushed it and then died, or another driver ran it
        return Outcome(exp.name, "exists", rev=pushed, node=node)
    work_dir = Path(origin.work_dir or tempfile.gettempdir())
    work_dir.mkdir(parents=True, exist_ok=True)
    prefix = f"{CLONE_PREFIX}{exp.name}-{origin.commit[:10]}-"
    remove_stale_clones(work_dir, prefix)
    scratch = Path(tempfile.mkdtemp(prefix=f"{prefix}{os.getpid()}-", dir=work_dir))
    log = scratch / "exp.log"
    try:
        repo = _clone(origin, scratch, log)
        if isinstance(repo, str):
            return Outcome(exp.name, "failed", time.monotonic() - start, node=node, log_tail=f"{repo}\n{_tail(log)}")
        pull = ["--pull"] if origin.dvc_remote else []
        run = ["dvc", "exp", "run", *pull, "--name", exp.name, *[a for o in exp.overrides for a in ("-S", o)]]
        cache = ["-r", origin.dvc_remote, "--run-cache"] if origin.dvc_remote else ["--no-cache"]
        for cmd in (run, ["dvc", "exp", "push", *cache, origin.git_remote, exp.name]):
            if run_logged(cmd, repo, log) != 0:
                return Outcome(exp.name, "failed", time.monotonic() - start, node=node, log_tail=_tail(log))
        rev = _git("rev-parse", "--verify", "--quiet", ref, cwd=repo).stdout.strip()
        return Outcome(exp.name, "done", time.monotonic() - start, rev=rev, node=node)
    finally:
        remove_tree(scratch)
        # again: a dead attempt's last processes may have written into its clone after the first
        # removal, until the raylet's subreaper killed them
        remove_stale_clones(work_dir, prefix)


def _crash_outcome(exp: Experiment, err: Exception, seconds: float) -> Outcome:
    first = str(err).strip().splitlines()[:3]
    return Outcome(exp.name, "failed", seconds, log_tail=f"{type(err).__name__}: " + "\n".join(first))


def run_on_ray(experiments: list[Experiment], origin: Origin, address: str | None, echo: Callable[[str], None],
               max_retries: int = 3) -> list[Outcome]:
    """Run the experiments as Ray tasks on the cluster at ``address``; their outcomes as they end.

    ``address`` None: Ray's own rule ($RAY_ADDRESS, else the cluster last started on this
    machine, else a new single-machine Ray). Ctrl-C cancels the tasks submitted so far, waits for
    them to stop (at most CANCEL_GRACE_S) and re-raises.
    """
    import ray

    check_address(address)
    ray.init(address=address, logging_level="ERROR")
    pending: dict = {}
    outcomes: list[Outcome] = []
    try:
        task = ray.remote(run_experiment)
        start, has_gpus = time.monotonic(), ray.cluster_resources().get("GPU", 0) > 0
        for exp in experiments:
            exp = Experiment(exp.name, exp.overrides, exp.cpus, float(has_gpus) if exp.gpus is None else exp.gpus)
            ref = task.options(num_cpus=exp.cpus, num_gpus=exp.gpus, max_retries=max_retries, retry_exceptions=False,
                               name=f"dvc exp run {exp.name}").remote(origin, exp)
            pending[ref] = exp
            echo(f"{exp.name}: submitted ({exp.describe()})")
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in done:
                exp = pending.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayError as err:  # e.g. its worker died more than max_retries times
                    outcome = _crash_outcome(exp, err, time.monotonic() - start)
                echo(outcome.line())
                outcomes.append(outcome)
        return outcomes
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref)
        echo(f"interrupted: cancelled {len(pending)} experiment(s): {', '.join(e.name for e in pending.values())}")
        if pending:
            ray.wait(list(pending), num_returns=len(pending), timeout=CANCEL_GRACE_S)
        raise
    finally:
        ray.shutdown()


def check_address(address: str | None, timeout_s: float = 5.0) -> None:
    """Fail at once when nothing listens at a host:port address (ray.init would wait for minutes)."""
    from pipeline.config import ConfigError

    host, _, port = (address or "").rpartition(":")
    if not host or not port.isdigit() or "://" in address:
        return  # no address, "auto", or a ray:// client address: Ray's own rules
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as err:
        raise ConfigError(f"--address {address}: no Ray cluster answers there ({err.strerror or err}); "
                          "start one with `ray start --head --port PORT`") from None


def task_resources(cfg) -> tuple[float, float | None]:
    """(CPUs, GPUs) of one experiment's task, from its params.

    Its stages run one after another, so it needs the most torch threads any stage asks for (0,
    torch's default, counts as 1: Ray sets OMP_NUM_THREADS to the task's CPUs, and torch follows
    it). GPUs: 1 with ``device: cuda``, 0 with cpu, None (1 if the cluster has GPUs) with auto.
    """
    threads = (cfg.iql.threads, cfg.ipl.threads, cfg.pt.threads, cfg.task_similarity.threads, cfg.target.pebble.cpu_threads)
    return float(max(1, *threads)), {"cuda": 1.0, "cpu": 0.0}.get(cfg.device)


def uncommitted_changes(repo: Path) -> tuple[list[str], list[str]]:
    """Files that differ from HEAD (tracked, or untracked and not ignored), split into
    (those the pipeline reads: dvc.yaml, a stage's deps or params file; the others)."""
    from dvc.repo import Repo

    status = _git("status", "--porcelain", "--untracked-files=all", cwd=repo)
    if status.returncode != 0:
        raise RuntimeError(f"git status: {status.stderr.strip()}")
    changed = [line[3:].split(" -> ")[-1] for line in status.stdout.splitlines()]
    if not changed:
        return [], []
    with Repo(str(repo)) as dvc_repo:
        inputs = {"dvc.yaml"}
        for stage in dvc_repo.index.stages:
            inputs.update(os.path.relpath(dep.fs_path, repo) for dep in stage.deps)
    read = [f for f in changed if any(f == i or f.startswith(f"{i}/") for i in inputs)]
    return read, [f for f in changed if f not in read]


def pull_experiment(git_remote: str, name: str, dvc_remote: str | None, cwd: Path) -> None:
    """Bring an experiment pushed to a shared git remote into the driver's repo."""
    cache = ["-r", dvc_remote] if dvc_remote else ["--no-cache"]
    subprocess.run(["dvc", "exp", "pull", *cache, git_remote, name], cwd=cwd, env=_env(), check=True,
                   capture_output=True, text=True)
