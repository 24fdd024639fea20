"""`pearl study`: queue a paper study as DVC experiments, and turn `dvc exp show` into its table."""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import typer

from pipeline.config import ConfigError, load_config
from pipeline.studies import STUDIES, Pair, Study, get_study, point_overrides, similarity_rows, study_table, write_report, experiments_from_exp_show
from stages.common import PARAMS_OPTION, friendly_errors

study_app = typer.Typer(help="The paper's studies as DVC experiments (queue them, then report them).",
                        no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)

PAIR_OPTION = typer.Option(None, "--pair", help="source:target (repeatable); default: the params' first pair "
                                                "(quick profile) or the paper's pairs of the study (paper profile)")


def _study(name: str) -> Study:
    try:
        return get_study(name)
    except KeyError as err:
        raise typer.BadParameter(str(err.args[0])) from None


def _pairs(study: Study, pair: list[str] | None, params: Path) -> tuple[Pair, ...]:
    cfg = load_config(params)
    if pair:
        bad = [p for p in pair if p.count(":") != 1]
        if bad:
            raise typer.BadParameter(f"--pair {bad[0]!r}: expected source:target, e.g. faucet-close:window-open")
        return tuple(tuple(p.split(":")) for p in pair)  # type: ignore[return-value]
    if cfg.profile == "paper" or study.all_pairs_in_quick:
        return study.paper_pairs
    return ((cfg.sources[0], cfg.targets[0]),)


def _dvc(*args: str, capture: bool = False) -> subprocess.CompletedProcess:
    if shutil.which("dvc") is None:
        raise typer.BadParameter("dvc is not on PATH: activate the project's .venv (make run sets it up)")
    return subprocess.run(["dvc", *args], check=True, text=True, capture_output=capture)


def _check_overrides(params: Path, overrides: list[str], name: str):
    """Apply the overrides to a copy of params.yaml and validate it, before DVC queues anything; the config."""
    from dvc.utils.hydra import apply_overrides

    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "params.yaml"
        shutil.copyfile(params, copy)
        apply_overrides(str(copy), overrides)
        try:
            return load_config(copy)
        except ConfigError as err:
            raise ConfigError(f"experiment {name}: {err}") from None


def existing_experiments() -> set[str]:
    listing = _dvc("exp", "list", "--all-commits", "--name-only", capture=True).stdout
    return {line.strip() for line in listing.splitlines() if line.strip()}


@study_app.command("list")
def list_studies() -> None:
    """The studies, their axis values and the cells each experiment trains."""
    for study in STUDIES.values():
        cells = sorted({c.column for p in study.points for c in p.cells})
        typer.echo(f"{study.name:14s} {study.paper:15s} {study.axis} in {[p.value for p in study.points]}: {', '.join(cells)}")


EXECUTOR_OPTION = typer.Option("queue", help="queue: `dvc exp run --queue` on this machine; ray: one Ray task "
                                           "per experiment, on the cluster at --address (README: Ray cluster)")
ADDRESS_OPTION = typer.Option(None, help="--executor ray: the cluster's head, e.g. 10.0.0.1:6379 "
                                         "(default: $RAY_ADDRESS, else the cluster last started here, else a new Ray)")
GIT_REMOTE_OPTION = typer.Option(None, help="--executor ray: a git remote that every node reaches and that holds "
                                            "HEAD (default: this repository's path: one machine or a shared file system)")
DVC_REMOTE_OPTION = typer.Option(None, help="--executor ray: a DVC remote of the committed .dvc/config that the "
                                            "nodes pull from and push to (default: they share this repository's DVC cache by its path)")
CPUS_OPTION = typer.Option(None, min=0.01, help="--executor ray: CPUs per experiment (default: the most torch threads its params ask for)")
GPUS_OPTION = typer.Option(None, min=0, help="--executor ray: GPUs per experiment (default: 1 with device cuda, "
                                             "or auto on a cluster with GPUs; else 0)")
RETRIES_OPTION = typer.Option(3, min=0, help="--executor ray: retries of an experiment whose worker or node died")


@dataclass(frozen=True)
class RayOptions:
    address: str | None
    git_remote: str | None
    dvc_remote: str | None
    cpus: float | None
    gpus: float | None
    retries: int


def _submit(experiments: list[tuple[str, list[str]]], params: Path, executor: str, ray_options: RayOptions,
            replace: bool, dry_run: bool, start: bool, jobs: int, report_hint: str) -> None:
    """Run the experiments (name, -S overrides) through `dvc queue` or as Ray tasks."""
    if executor not in ("queue", "ray"):
        raise typer.BadParameter(f"--executor {executor!r}: expected queue or ray")
    configs = [_check_overrides(params, overrides, exp) for exp, overrides in experiments]
    if executor == "ray":
        return _submit_to_ray(experiments, configs, ray_options, replace, dry_run, report_hint)
    done = set() if dry_run else existing_experiments()
    for exp, overrides in experiments:
        command = ["exp", "run", "--queue", "--name", exp] + [arg for o in overrides for arg in ("-S", o)]
        if dry_run:
            typer.echo("dvc " + " ".join(f"'{a}'" if " " in a or "{" in a else a for a in command))
            continue
        if exp in done and not replace:
            typer.echo(f"{exp}: exists already, skipped (--replace requeues it)")
            continue
        if exp in done:
            _dvc("exp", "remove", exp)
        _dvc(*command)
    if start and not dry_run:
        _dvc("queue", "start", "--jobs", str(jobs))
        typer.echo(f"started {jobs} worker(s); `dvc queue status` to follow, then {report_hint}")


def _submit_to_ray(experiments: list[tuple[str, list[str]]], configs: list, opts: RayOptions, replace: bool,
                   dry_run: bool, report_hint: str) -> None:
    """One Ray task per experiment, each `dvc exp run` in a clone of HEAD; exit 1 if one failed, 130 on Ctrl-C."""
    from pipeline.executors import Experiment, Origin, pull_experiment, run_on_ray, task_resources, uncommitted_changes

    tasks = []
    for (exp, overrides), cfg in zip(experiments, configs):
        cpus, gpus = task_resources(cfg)
        tasks.append(Experiment(exp, tuple(overrides), opts.cpus or cpus, gpus if opts.gpus is None else opts.gpus))
    if dry_run:
        for task in tasks:
            typer.echo(f"ray task ({task.describe()}): " + shlex.join(["dvc", "exp", "run", "--name", task.name,
                                                                        *[a for o in task.overrides for a in ("-S", o)]]))
        return
    repo = Path(_git_out("rev-parse", "--show-toplevel"))
    commit = _git_out("rev-parse", "HEAD")
    read, others = uncommitted_changes(repo)
    if read:
        raise ConfigError(f"uncommitted changes to {', '.join(read[:5])}: the Ray workers run commit {commit[:7]}, "
                          "commit them first")
    if others:
        typer.echo(f"note: {len(others)} changed file(s) that no stage reads are not in commit {commit[:7]}: "
                   f"{', '.join(others[:3])}", err=True)
    done = existing_experiments()
    for task in [t for t in tasks if t.name in done]:
        if not replace:
            typer.echo(f"{task.name}: exists already, skipped (--replace runs it again)")
            tasks.remove(task)
            continue
        _dvc("exp", "remove", task.name)
        if opts.git_remote:  # the workers' origin may hold it too (an error if not: no matter)
            subprocess.run(["dvc", "exp", "remove", "--git-remote", opts.git_remote, task.name], capture_output=True)
    if not tasks:
        return
    cache_dir = None if opts.dvc_remote else _dvc("cache", "dir", capture=True).stdout.strip()
    origin = Origin(opts.git_remote or str(repo), commit, cache_dir=cache_dir, dvc_remote=opts.dvc_remote)
    try:
        outcomes = run_on_ray(tasks, origin, opts.address, typer.echo, max_retries=opts.retries)
    except KeyboardInterrupt:
        sys.exit(130)
    if opts.git_remote:  # the workers pushed to the shared remote: bring the experiments here
        for outcome in outcomes:
            if outcome.status != "failed":
                pull_experiment(opts.git_remote, outcome.name, opts.dvc_remote, repo)
    failed = [o.name for o in outcomes if o.status == "failed"]
    typer.echo(f"{len(outcomes) - len(failed)} experiment(s) done, {len(failed)} failed{': ' if failed else ''}"
               f"{', '.join(failed)}; next: {report_hint}")
    if failed:
        sys.exit(1)


def _git_out(*args: str) -> str:
    return subprocess.run(["git", *args], check=True, text=True, capture_output=True).stdout.strip()


@study_app.command()
def queue(
    name: str = typer.Argument(..., help=f"one of {', '.join(STUDIES)}"),
    pair: list[str] = PAIR_OPTION,
    seeds: int = typer.Option(None, min=1, help="seeds per run (trained batched); default: 2, store-draws 5 (the table's)"),
    start: bool = typer.Option(False, help="also start the queue (`dvc queue start -j JOBS`)"),
    jobs: int = typer.Option(1, min=1, help="parallel queue workers with --start (one per free core)"),
    replace: bool = typer.Option(False, help="remove and requeue experiments of this study that exist already"),
    dry_run: bool = typer.Option(False, help="print the `dvc exp run` commands only"),
    executor: str = EXECUTOR_OPTION,
    address: str = ADDRESS_OPTION,
    git_remote: str = GIT_REMOTE_OPTION,
    dvc_remote: str = DVC_REMOTE_OPTION,
    cpus: float = CPUS_OPTION,
    gpus: float = GPUS_OPTION,
    retries: int = RETRIES_OPTION,
    params: Path = PARAMS_OPTION,
) -> None:
    """Queue one DVC experiment per point of study NAME (the quick profile adds a small evaluation budget)."""
    with friendly_errors():
        study = _study(name)
        pairs = _pairs(study, pair, params)
        cfg = load_config(params)
        seeds = seeds or study.default_seeds
        experiments = [(study.experiment_name(point), point_overrides(study, point, pairs, seeds, cfg)) for point in study.points]
        _submit(experiments, params, executor, RayOptions(address, git_remote, dvc_remote, cpus, gpus, retries),
                replace, dry_run, start, jobs, f"`pearl study report {name}`")


@study_app.command()
def sweep(
    profile: str = typer.Argument(..., help="a profile of profiles/, e.g. paper"),
    start: bool = typer.Option(False, help="--executor queue: also start the queue (`dvc queue start -j JOBS`)"),
    jobs: int = typer.Option(1, min=1, help="parallel queue workers with --start"),
    replace: bool = typer.Option(False, help="remove and run again the experiments that exist already"),
    dry_run: bool = typer.Option(False, help="print the experiments only"),
    executor: str = EXECUTOR_OPTION,
    address: str = ADDRESS_OPTION,
    git_remote: str = GIT_REMOTE_OPTION,
    dvc_remote: str = DVC_REMOTE_OPTION,
    cpus: float = CPUS_OPTION,
    gpus: float = GPUS_OPTION,
    retries: int = RETRIES_OPTION,
    params: Path = PARAMS_OPTION,
) -> None:
    """Split profile PROFILE into one DVC experiment per pair of its table (the paper: 8 Meta-World + 2
    Robomimic), each training that pair's columns, named <profile>-<source>-<target>."""
    from pipeline.config import load_params
    from pipeline.profiles import profile_params
    from pipeline.studies import pair_sweep

    with friendly_errors():
        experiments = pair_sweep(load_params(params), profile_params(profile), profile)
        _submit(experiments, params, executor, RayOptions(address, git_remote, dvc_remote, cpus, gpus, retries),
                replace, dry_run, start, jobs, "`dvc exp show`")


@study_app.command("report")
def report_study(
    name: str = typer.Argument(..., help=f"one of {', '.join(STUDIES)}"),
    pair: list[str] = PAIR_OPTION,
    exp_json: Path = typer.Option(None, help="a saved `dvc exp show --json -A` output instead of calling dvc"),
    paper_results: Path = typer.Option(Path("reports/paper_results.json"), help="the paper's numbers"),
    out_dir: Path = typer.Option(Path("reports/studies"), help="writes <study>.md, .json and .png here"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Tabulate and plot study NAME from its DVC experiments (success, label and reward-model accuracy)."""
    with friendly_errors():
        study = _study(name)
        pairs = _pairs(study, pair, params)
        if exp_json:
            rows = json.loads(exp_json.read_text())
        else:
            rows = json.loads(_dvc("exp", "show", "--json", "--all-commits", capture=True).stdout)
        experiments = experiments_from_exp_show(rows)
        if study.name == "task-similarity":
            table = similarity_rows(experiments, study, read_file=git_show)
        else:
            table = study_table(study, experiments, pairs, read_file=git_show if study.replication else None)
        found = [experiments[study.experiment_name(p)] for p in study.points if study.experiment_name(p) in experiments]
        if not found:
            raise typer.BadParameter(f"no experiment of study {name!r} found; queue it: pearl study queue {name} --start")
        paper = json.loads(paper_results.read_text()) if paper_results.is_file() else {}
        paths = write_report(study, table, paper, budget_line(found[0]["params"]), out_dir)
        typer.echo(paths[0].read_text())
        typer.echo("wrote " + ", ".join(map(str, paths)))


def git_show(rev: str, path: str) -> str:
    return subprocess.run(["git", "show", f"{rev}:{path}"], check=True, text=True, capture_output=True).stdout


def budget_line(params: dict) -> str:
    """The budget the experiments ran with, read from their own params."""
    runs = params.get("runs") or {}
    seeds = "/".join(str(s) for s in sorted({r.get("seeds") for r in runs.values()})) or "?"
    iql, evaluation = params.get("iql", {}), params.get("eval", {})
    return (f"Budget ({params.get('profile', '?')} profile): {seeds} seeds per run, {iql.get('steps')} IQL steps, "
            f"{evaluation.get('episodes')} evaluation episodes per seed, {params.get('labels', {}).get('num_labels')} labels.")


DEFAULT_ALIGNER = "cpa_rank"


@study_app.command("label-accuracy")
def label_accuracy(
    methods: str = typer.Option("cpa,cpa_fused,similarity,random_prior,cpa_rank", help="comma-separated label methods"),
    seeds: str = typer.Option("0,1,2", help="seeds, e.g. 0,1,2 (data and labels)"),
    recipes: str = typer.Option("scripted,curriculum", help="target data recipes: scripted, curriculum (collected and cached)"),
    pebble: list[str] = typer.Option(None, "--pebble", help="task=path of a PEBBLE run's target store (recipe 'pebble'), repeatable"),
    robomimic: bool = typer.Option(False, help="also the Robomimic pairs square->lift, square->can"),
    pair: list[str] = typer.Option(None, "--pair", help="source:target (repeatable); default: the 8 Meta-World paper pairs"),
    variant: list[str] = typer.Option(None, "--variant", help="NAME=METHOD:key=value[;key=value]: a method with "
                                      "overridden labels.<METHOD> knobs, reported as row NAME (repeatable)"),
    data_dir: Path = typer.Option(Path("data/label-accuracy"), help="cache of the collected stores (one collected with other params is refused: delete it or use another folder)"),
    out: Path = typer.Option(Path("reports/studies/label-accuracy"), help="writes <out>.md and <out>.json"),
    append: bool = typer.Option(False, help="keep the rows of an existing <out>.json, replacing those measured again"),
    data_tag: str = typer.Option("", help="appended to each row's data recipe, e.g. '-ramp0.5' for a curriculum variant in --params"),
    params: Path = PARAMS_OPTION,
) -> None:
    """Label accuracy of every paper pair x method x seed x data recipe (no training; params: the rest)."""
    from pipeline.label_accuracy import METAWORLD_PAIRS, ROBOMIMIC_PAIRS, HarnessPlan, markdown, run_harness
    from pipeline.labels import registry

    with friendly_errors():
        from pipeline.atomic import atomic_write_text
        from pipeline.config import load_params

        method_list = tuple(m.strip() for m in methods.split(",") if m.strip())
        for m in method_list:
            try:
                registry.get(m)
            except ValueError as err:
                raise typer.BadParameter(f"--methods: {err}") from None
        stores = {}
        for item in pebble or []:
            task, _, path = item.partition("=")
            if not path:
                raise typer.BadParameter(f"--pebble {item!r}: expected task=path/to/store.zarr")
            stores[task] = Path(path)
        pairs = tuple(tuple(p.split(":")) for p in pair) if pair else METAWORLD_PAIRS + (ROBOMIMIC_PAIRS if robomimic else ())
        recipe_list = tuple(r for r in recipes.split(",") if r) + (("pebble",) if stores else ())
        plan = HarnessPlan(pairs, method_list, tuple(int(s) for s in seeds.split(",")), recipe_list, stores, data_dir,
                           tuple(_variant(v) for v in variant or []))
        rows = run_harness(load_params(params), plan, lambda r: typer.echo(
            f"{r['data']} seed {r['seed']} {r['source']}->{r['target']} {r['method']}: "
            f"accuracy {r['accuracy'] if r['accuracy'] is None else round(r['accuracy'], 3)}, {r['seconds']:.1f} s"))
        rows = [{**r, "data": r["data"] + data_tag} for r in rows]
        # <out>.json, not with_suffix: an out such as reports/ramp0.5 keeps its whole name
        json_path, md_path = out.parent / f"{out.name}.json", out.parent / f"{out.name}.md"
        if append and json_path.is_file():
            rows = merge_rows(json.loads(json_path.read_text())["rows"], rows)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(json_path, json.dumps({"default_method": DEFAULT_ALIGNER, "rows": rows}, indent=1) + "\n")
        atomic_write_text(md_path, markdown(rows, DEFAULT_ALIGNER))
        typer.echo(f"wrote {md_path} and {json_path}")


def _variant(text: str) -> tuple[str, str, dict]:
    """``name=method:key=value;key=value`` -> (name, method, {key: YAML value})."""
    import yaml

    name, _, rest = text.partition("=")
    method, _, knobs = rest.partition(":")
    if not name or not method or not knobs:
        raise typer.BadParameter(f"--variant {text!r}: expected NAME=METHOD:key=value[;key=value]")
    overrides = {}
    for item in knobs.split(";"):
        key, _, value = item.partition("=")
        overrides[key] = yaml.safe_load(value)
    return name, method, overrides


def merge_rows(old: list[dict], new: list[dict]) -> list[dict]:
    """Old rows not measured again, then the new ones (a row is keyed by data, pair, method, seed)."""
    def key(row: dict) -> tuple:
        return row["data"], row["source"], row["target"], row["method"], row["seed"]
    fresh = {key(r) for r in new}
    return [r for r in old if key(r) not in fresh] + new
