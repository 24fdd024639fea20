"""A 4-point tiny study through `--executor ray` (2 local Ray nodes of 1 CPU) vs `dvc queue start -j 2`.

Usage: python benchmarks/study_executor.py [--study rpt-lambda] [--out reports/benchmarks/study_executor.json]
Both run on the same machine in the same call, each in its own fresh copy of the repository
(tiny profile, so neither reuses the other's DVC cache); the result is the ratio of their wall
times (ray / queue), from the first submit to the last experiment recorded. The Ray cluster is
started before its clock starts (a cluster outlives a study); its start-up time is reported apart.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import typer

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pipeline.studies import experiments_from_exp_show, get_study  # noqa: E402
from tests.test_study_ray import Cluster, sh, tiny_repo  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def wait_for_queue(repo: Path, env: dict, timeout_s: float) -> None:
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        status = sh(["dvc", "queue", "status"], repo, env).stdout
        if not any(word in status for word in ("Queued", "Running")):
            if "Failed" in status:
                raise SystemExit(f"dvc queue: an experiment failed:\n{status}")
            return
        time.sleep(2)
    raise SystemExit(f"dvc queue still busy after {timeout_s} s")


def recorded(repo: Path, env: dict, names: set[str]) -> bool:
    shown = experiments_from_exp_show(json.loads(sh(["dvc", "exp", "show", "--json"], repo, env).stdout))
    return names <= set(shown)


def main(study: str = "rpt-lambda", out: Path = Path("reports/benchmarks/study_executor.json"),
         timeout_s: float = 3600) -> None:
    names = {get_study(study).experiment_name(p) for p in get_study(study).points}
    if len(names) != 4:
        raise typer.BadParameter(f"--study {study}: has {len(names)} points, the benchmark wants 4")
    root = Path(tempfile.mkdtemp(prefix="bench-", dir="/tmp"))
    cluster = Cluster(root)
    env = cluster.env
    load_before = os.getloadavg()
    try:
        queue_repo = tiny_repo(REPO, root / "queue")
        start = time.perf_counter()
        sh(["pearl", "study", "queue", study], queue_repo, env)
        sh(["dvc", "queue", "start", "--jobs", "2"], queue_repo, env)
        wait_for_queue(queue_repo, env, timeout_s)
        queue_s = time.perf_counter() - start
        sh(["dvc", "queue", "stop"], queue_repo, env)  # its idle workers, before the copy is removed
        assert recorded(queue_repo, env, names), "dvc queue: not every experiment was recorded"

        ray_repo = tiny_repo(REPO, root / "ray-repo")
        cluster_start = time.perf_counter()
        cluster.start()
        cluster_s = time.perf_counter() - cluster_start
        start = time.perf_counter()
        sh(["pearl", "study", "queue", study, "--executor", "ray", "--address", cluster.address], ray_repo, env)
        ray_s = time.perf_counter() - start
        assert recorded(ray_repo, env, names), "ray: not every experiment was recorded"
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)
    result = {
        "study": study, "experiments": len(names), "profile": "tiny (tests/test_e2e.py tiny_profile)",
        "dvc_queue_jobs_2_s": round(queue_s, 1), "ray_2_nodes_1_cpu_s": round(ray_s, 1),
        "ray_over_queue": round(ray_s / queue_s, 3), "ray_cluster_start_s": round(cluster_s, 1),
        "cpus": os.cpu_count(), "load_avg_1min_before": round(load_before[0], 2),
        "load_avg_1min_after": round(os.getloadavg()[0], 2),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    typer.run(main)
