"""The paper's studies as DVC experiments: what each one queues, and its table from `dvc exp show`.

A study is a list of experiments on one axis (a parameter, or the label set). Every experiment
empties the table's ``columns`` (its pairs need not be a sources x targets rectangle), replaces
``runs`` by the study's own cells (named ``<source>-<target>-<labels>-<reward>`` like the main
table's) and sets the axis value with ``-S`` overrides, so one queued experiment trains only the
cells that the study compares; the stages it shares with other experiments (source, target, label
sets) come from DVC's run cache.

The quick profile adds :func:`quick_budget` (IQL capped at ``QUICK_IQL_SAMPLES``, fewer evaluation episodes, no videos)
so that every study fits a 2-core machine; the paper profile runs the same experiments at full size on the
paper's task pairs. A replication study (``store-draws``) is the exception: it reruns the results
table's own cells at the profile's budget under other values of ``seed`` (new source and target data,
label draws, model seeds), and its report pools every point's seeds into one interval per cell with the
points as strata, the spread between data draws that one table's intervals over IQL seeds leave out.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass

from pipeline import stats
from pipeline.atomic import atomic_file, atomic_write_text
from pipeline.reward import registry as reward_registry

Pair = tuple[str, str]

# at most 3000 x 256 IQL samples (3000 steps at batch 256, 12000 at 64: the cut caps compute, whatever the batch),
# 10 final and 5 curve episodes per seed, no video (2-seed IQL at 256 x 3000: 133-147 s on the Robomimic pairs, under load)
QUICK_IQL_SAMPLES = 3000 * 256  # IQL steps x batch_size
QUICK_BUDGET = {"eval.episodes": 10, "eval.curve_episodes": 5}


def quick_budget(cfg) -> list[str]:
    """The quick study budget as overrides; it only ever lowers what the profile asks for."""
    steps = min(cfg.iql.steps, QUICK_IQL_SAMPLES // cfg.iql.batch_size)  # >= 11: batch_size <= 65536
    return [f"iql.steps={steps}", f"iql.eval_interval={min(cfg.iql.eval_interval, steps)}",
            f"eval.episodes={min(cfg.eval.episodes, QUICK_BUDGET['eval.episodes'])}",
            f"eval.curve_episodes={min(cfg.eval.curve_episodes, QUICK_BUDGET['eval.curve_episodes'])}",
            "video.enabled=false"]


@dataclass(frozen=True)
class Cell:
    """One run of an experiment: a label method and a reward model (IQL policy)."""

    labels: str
    reward: str

    def run_name(self, pair: Pair) -> str:
        return f"{pair[0]}-{pair[1]}-{self.labels}-{self.reward}"

    @property
    def column(self) -> str:
        label = {"scripted": "", "cpa": "+CPA", "mixed": "+CPA", "few_shot_oracle": " (oracle only)",
                 "noisy": " (noisy)", "similarity": "+Sim", "cpa_rank": "+CPA-rank"}.get(self.labels, f"+{self.labels}")
        return reward_registry.title(self.reward) + label


@dataclass(frozen=True)
class Point:
    """One experiment: the axis value, its -S overrides and the cells it trains."""

    value: float | str
    overrides: tuple[str, ...]
    cells: tuple[Cell, ...]


@dataclass(frozen=True)
class Study:
    name: str
    title: str
    paper: str  # where the paper reports it
    axis: str  # the parameter (or label setting) the points vary
    points: tuple[Point, ...]
    paper_pairs: tuple[Pair, ...]  # the pairs the paper shows (used with the paper profile)
    paper_table: str | None = None  # key in reports/paper_results.json, if the paper gives numbers
    notes: str = ""
    required_labels: tuple[str, ...] = ()  # label sets every point needs besides its cells'
    all_pairs_in_quick: bool = False  # the quick profile runs the paper's pairs too (cheap studies)
    replication: bool = False  # the profile's own budget, the control and ground-truth rows, pooled rows
    default_seeds: int = 2  # seeds per run unless `pearl study queue --seeds` says otherwise

    def experiment_name(self, point: Point) -> str:
        value = point.value  # git ref names: 0.1 -> 0p1
        text = str(value).replace(".", "p").replace("-", "m") if isinstance(value, (int, float)) else str(value)
        return f"{self.name}-{text}"

    def label_methods(self, point: Point) -> list[str]:
        return sorted({cell.labels for cell in point.cells} | set(self.required_labels))


RPT_CPA = Cell("cpa", "rpt")
# the quick profile's results-table columns (params.yaml `columns`; a test keeps the two in step)
TABLE_CELLS = (Cell("scripted", "pt"), Cell("similarity", "pt"), Cell("cpa", "pt"), RPT_CPA, Cell("cpa_rank", "rpt"))
STORE_DRAWS = (0, 1, 2)


def _few_shot_point(oracle: int) -> Point:
    if not oracle:  # no oracle labels at all: RPT on pure CPA labels, and PT has nothing to learn from
        return Point(0, ("labels.mixed.oracle_labels=0",), (Cell("mixed", "rpt"),))
    return Point(oracle, (f"labels.mixed.oracle_labels={oracle}", f"labels.few_shot_oracle.oracle_labels={oracle}"),
                 (Cell("mixed", "rpt"), Cell("few_shot_oracle", "pt")))


def _sweep(name: str, key: str, values: tuple[float, ...], paper: str, pairs: tuple[Pair, ...], notes: str = "") -> Study:
    return Study(name, f"RPT+CPA across {key}", paper, key,
                 tuple(Point(v, (f"{key}={v}",), (RPT_CPA,)) for v in values), pairs, notes=notes)


METAWORLD_PAIRS: tuple[Pair, ...] = tuple((s, t) for s in ("button-press", "faucet-close")
                                         for t in ("window-open", "door-close", "drawer-open", "sweep-into"))
SWEEP_PAIRS: tuple[Pair, ...] = (("button-press", "sweep-into"), ("faucet-close", "window-open"), ("square-mh", "lift-mh"))

STUDIES: dict[str, Study] = {study.name: study for study in (
    Study("few-shot", "Few-shot: RPT on F_oracle scripted + (N - F_oracle) CPA labels vs PT on the F_oracle scripted labels alone",
          "Fig. 4", "labels.mixed.oracle_labels", tuple(_few_shot_point(f) for f in (0, 5, 10, 15, 20)),
          (("faucet-close", "door-close"), ("faucet-close", "window-open"), ("square-mh", "lift-mh")),
          notes="PT (oracle only) is trained on exactly the mixed set's scripted pairs; at F_oracle = 0 it has no labels."),
    Study("label-noise", "Label noise: PT vs RPT on scripted labels with a fraction flipped", "Fig. 5",
          "labels.noisy.flip_fraction",
          tuple(Point(p, (f"labels.noisy.flip_fraction={p}",), (Cell("noisy", "pt"), Cell("noisy", "rpt"))) for p in (0.1, 0.2, 0.3)),
          (("faucet-close", "door-close"), ("faucet-close", "window-open"), ("square-mh", "lift-mh"))),
    Study("cost-function", "CPA cost function: Euclidean vs cosine (RPT+CPA)", "Table 2", "cpa.cost",
          tuple(Point(c, (f"cpa.cost={c}",), (RPT_CPA,)) for c in ("euclidean", "cosine")),
          (("button-press", "sweep-into"), ("faucet-close", "window-open"), ("square-mh", "lift-mh")),
          paper_table="table_cost_functions"),
    Study("num-source", "Number of source trajectories M (RPT+CPA)", "Table 6", "source.num_trajectories",
          tuple(Point(m, (f"source.num_trajectories={m}",), (RPT_CPA,)) for m in (4, 8, 16)),
          (("button-press", "drawer-open"), ("faucet-close", "window-open")), paper_table="table_num_source_trajectories"),
    _sweep("rpt-lambda", "rpt.lambda", (0.001, 0.01, 0.1, 1.0), "App. E, Fig. 7", SWEEP_PAIRS),
    _sweep("rpt-alpha", "rpt.alpha", (0.001, 0.01, 0.1, 1.0), "App. E, Fig. 8", SWEEP_PAIRS),
    _sweep("rpt-eta", "rpt.eta", (0.1, 1.0, 10.0, 50.0, 100.0, 200.0), "App. E, Fig. 9", SWEEP_PAIRS,
           notes="The paper sweeps eta in {0.1, 1, 10} on Window Open and Lift-MH and {50, 100, 200} on Sweep Into; "
                 "with entropy_reduction: sum a segment's joint entropy h stays between 10 and 100 nats here, so the "
                 "hinge max(0, eta - h) is never active for eta <= 10 and always active for eta >= 100, where eta "
                 "only shifts the loss: both ends train identical models, only eta = 50 differs."),
    Study("task-similarity", "Task similarity (RBM reconstruction error, JSD, VAE latent distance) vs CPA accuracy",
          "App. F.1", "pairs", (Point("meta-world", (), ()),), METAWORLD_PAIRS, required_labels=("cpa",),
          all_pairs_in_quick=True, notes="No policy is trained: the experiment collects the 8 pairs' datasets, labels them "
          "with CPA and runs the task-similarity stage."),
    Study("store-draws", "The results table over draws of the data: its cells, the control and the ground truth per value of `seed`",
          "Table 1 (replicated)", "seed", tuple(Point(s, (f"seed={s}",), TABLE_CELLS) for s in STORE_DRAWS),
          (("faucet-close", "window-open"),), replication=True, default_seeds=5,
          notes="`seed` draws the source and target data, the label pairs and the model seeds anew; every point runs "
                "at the profile's budget. A pooled row's interval is the stratified bootstrap of the results table "
                "(pipeline/stats.py) over every point's seeds, each point a stratum."),
)}


def get_study(name: str) -> Study:
    if name not in STUDIES:
        raise KeyError(f"unknown study {name!r}; known: {', '.join(STUDIES)}")
    return STUDIES[name]


# ---- queueing -------------------------------------------------------------------------------------

def hydra_dict(mapping: dict) -> str:
    """A nested dict in Hydra's override grammar (what `dvc exp run -S` parses)."""
    def value(v):
        if isinstance(v, dict):
            return hydra_dict(v)
        return str(v)
    return "{" + ", ".join(f"{k}: {value(v)}" for k, v in mapping.items()) + "}"


def point_overrides(study: Study, point: Point, pairs: tuple[Pair, ...], seeds: int, cfg) -> list[str]:
    """The -S overrides of one experiment: its pairs, label sets, runs, axis value and budget."""
    runs = {cell.run_name(pair): {"source": pair[0], "target": pair[1], "labels": cell.labels, "reward": cell.reward,
                                  "policy": "iql", "seeds": seeds}
            for pair in pairs for cell in point.cells}
    sources = sorted({p[0] for p in pairs})
    targets = sorted({p[1] for p in pairs})
    overrides = [f"sources=[{', '.join(sources)}]", f"targets=[{', '.join(targets)}]",
                 f"labels.methods=[{', '.join(study.label_methods(point))}]",
                 "columns=[]", "ipl_columns=[]", "~runs", f"+runs={hydra_dict(runs)}", "~ipl_runs", "+ipl_runs={}",
                 *point.overrides]
    if study.replication:  # the table's own budget; only the videos go
        return overrides + ["video.enabled=false"]
    return overrides + (quick_budget(cfg) if cfg.profile == "quick" else [])


# ---- the paper sweep: the paper profile, one experiment per pair -----------------------------------

def hydra_value(value) -> str:
    """A params value (scalar, list, mapping) in Hydra's override grammar."""
    import yaml

    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {hydra_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(hydra_value(v) for v in value) + "]"
    if isinstance(value, bool) or value is None:
        return {True: "true", False: "false", None: "null"}[value]
    if isinstance(value, str) and (not re.fullmatch(r"[A-Za-z_][\w./-]*", value) or yaml.safe_load(value) != value):
        return "'" + value.replace("\\", "\\\\").replace("'", "\\'") + "'"
    return str(value)


def profile_overrides(current: dict, wanted: dict, prefix: str = "", section=None) -> list[str]:
    """The -S overrides that turn params ``current`` into ``wanted``, by the profiles' merge rule
    (pipeline/profiles.py): config sections key by key, every other value whole. Hydra merges a
    mapping assigned to a mapping, so a mapping replaced whole is deleted first (``~key``)."""
    from pipeline.config import Config
    from pipeline.profiles import _section

    overrides = []
    for key, value in wanted.items():
        old, path, sub = current.get(key), f"{prefix}{key}", _section(section or Config, key)
        if old == value:
            continue
        if sub is not None and isinstance(value, dict) and isinstance(old, dict):
            overrides += profile_overrides(old, value, f"{path}.", sub)
        elif isinstance(value, dict):
            overrides += ([f"~{path}"] if key in current else []) + [f"+{path}={hydra_value(value)}"]
        else:
            overrides.append(f"{path}={hydra_value(value)}")
    return overrides


def pair_sweep(current: dict, profile: dict, name: str) -> list[tuple[str, list[str]]]:
    """(``<name>-<source>-<target>``, -S overrides) of one experiment per pair of a profile's table,
    applied to params ``current``.

    Each one is the profile with ``sources`` and ``targets`` (and the per-target label counts) cut
    to its pair, so it trains that pair's columns (IQL and IPL) and the stages they need, nothing
    of the other pairs. The pairs are the same-suite members of sources x targets, in the order of
    the results table: for the paper profile 8 Meta-World pairs and square-mh -> can-mh, lift-mh.
    """
    import copy

    from pipeline.config import cross_suite

    sweep = []
    for source, target in [(s, t) for s in profile["sources"] for t in profile["targets"] if not cross_suite(s, t)]:
        wanted = copy.deepcopy(profile)
        wanted.update(sources=[source], targets=[target])
        counts = wanted["labels"]["num_labels_by_target"]
        wanted["labels"]["num_labels_by_target"] = {k: v for k, v in counts.items() if k == target}
        sweep.append((f"{name}-{source}-{target}", profile_overrides(current, wanted)))
    return sweep


# ---- the report -----------------------------------------------------------------------------------

def experiments_from_exp_show(rows: list[dict]) -> dict[str, dict]:
    """Name -> {params, metrics, rev, timestamp} of every experiment in `dvc exp show --json` output.

    When a name appears under several baselines, the newest run wins. Experiments still queued or
    running (or failed) are left out: until they finish `dvc exp show` lists them with the workspace's
    or their baseline's metrics, which are not theirs.
    """
    found: dict[str, dict] = {}
    for baseline in rows:
        for group in baseline.get("experiments") or []:
            if (group.get("executor") or {}).get("state", "success") != "success":
                continue
            for rev in group.get("revs") or []:
                data, name = rev.get("data") or {}, rev.get("name")
                if not name or rev.get("error"):
                    continue
                entry = {"rev": rev.get("rev"), "timestamp": data.get("timestamp") or "",
                         "params": (data.get("params") or {}).get("params.yaml", {}).get("data", {}),
                         "metrics": {path: m.get("data", {}) for path, m in (data.get("metrics") or {}).items()}}
                if name not in found or entry["timestamp"] > found[name]["timestamp"]:
                    found[name] = entry
    return found


TASK_SIMILARITY_REPORT = "reports/task_similarity.json"


def similarity_rows(experiments: dict[str, dict], study: Study, read_file=None) -> list[dict]:
    """The task-similarity stage's per-pair rows (reports/task_similarity.json; reports/similarity.json
    in experiments run before issue 16 renamed it) of the study's experiment.

    `dvc exp show` drops lists from metrics, so the whole file is read from the experiment's commit
    with ``read_file(rev, path)`` when given (the metric is git-tracked, `cache: false`).
    """
    name = study.experiment_name(study.points[0])
    exp = experiments.get(name)
    if exp is None:
        return []
    if read_file is not None:
        try:
            report = json.loads(read_file(exp["rev"], TASK_SIMILARITY_REPORT))
        except Exception:  # an experiment from before the rename
            report = json.loads(read_file(exp["rev"], "reports/similarity.json"))
    else:
        report = exp["metrics"].get(TASK_SIMILARITY_REPORT) or exp["metrics"].get("reports/similarity.json", {})
    return [dict(row, experiment=name) for row in report.get("pairs", [])] + [{"pearson": report.get("pearson", {})}]


def _per_seed_success(exp: dict, path: str, read_file) -> list[float] | None:
    """An evaluation's per-seed success rates: `dvc exp show` drops lists from metrics, so they are
    read from the experiment's commit with ``read_file(rev, path)`` when given."""
    listed = exp["metrics"].get(path, {}).get("success")
    if listed is None and read_file is not None:
        try:
            listed = json.loads(read_file(exp["rev"], path)).get("success")
        except Exception:  # not in that commit: the row keeps its mean and std only
            return None
    return None if listed is None else [float(x) for x in listed]


def _success_metrics(exp: dict, path: str, read_file) -> dict:
    evaluation = exp["metrics"].get(path, {})
    out = {"success_mean": evaluation.get("success_mean"), "success_std": evaluation.get("success_std"),
           "episodes": evaluation.get("episodes_per_seed")}
    if read_file is not None or "success" in evaluation:
        out["success"] = _per_seed_success(exp, path, read_file)
    return out


def cell_metrics(exp: dict, cell: Cell, pair: Pair, read_file=None) -> dict:
    """Success (mean, std over seeds), label accuracy and reward-model accuracy of one cell."""
    run = cell.run_name(pair)
    metrics = exp["metrics"]
    reward = metrics.get(f"reports/rewards/{run}.json", {})
    labels = metrics.get(f"reports/labels/{pair[0]}-{pair[1]}-{cell.labels}.json", {})
    return {**_success_metrics(exp, f"reports/eval/{run}.json", read_file),
            "seeds": exp["params"].get("runs", {}).get(run, {}).get("seeds"),
            "label_accuracy": labels.get("accuracy"), "num_labels": labels.get("num_labels"),
            "reward_oracle_accuracy": reward.get("oracle_accuracy_all_pairs"),
            "reward_return_pearson": reward.get("return_pearson")}


BASELINE_ROWS = (("Ground truth (reference)", "ground-truth"), ("Control (no labels)", "control"))


def baseline_metrics(exp: dict, prefix: str, target: str, read_file=None) -> dict:
    """Success of the target's label-free control or ground-truth reference (stage baselines@<target>)."""
    return {**_success_metrics(exp, f"reports/eval/{prefix}-{target}.json", read_file),
            "seeds": exp["params"].get("control", {}).get("seeds")}


def study_table(study: Study, experiments: dict[str, dict], pairs: tuple[Pair, ...], read_file=None) -> list[dict]:
    """One row per (pair, point, cell) with its metrics; missing experiments are listed as such. A
    replication study adds the control and ground-truth rows per point and :func:`pooled_rows`."""
    rows = []
    for pair in pairs:
        for point in study.points:
            name = study.experiment_name(point)
            exp = experiments.get(name)
            base = {"pair": f"{pair[0]}->{pair[1]}", "value": point.value, "experiment": name}
            for cell in point.cells:
                rows.append({**base, "method": cell.column, **(cell_metrics(exp, cell, pair, read_file) if exp else {"missing": True})})
            for method, prefix in BASELINE_ROWS if study.replication else ():
                rows.append({**base, "method": method, **(baseline_metrics(exp, prefix, pair[1], read_file) if exp else {"missing": True})})
    return rows + (pooled_rows(rows) if study.replication else [])


def pooled_rows(rows: list[dict]) -> list[dict]:
    """Per (pair, method): the mean over every point's seeds and its 95% stratified bootstrap interval,
    each point one stratum (its seeds' rates and episodes, as the results table's intervals), and the
    points' mean label and reward-model accuracies. Points without per-seed rates are left out, and
    ``points`` says how many went in."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        if row.get("success"):
            groups.setdefault((row["pair"], row["method"]), []).append(row)
    pooled = []
    for (pair, method), members in groups.items():
        strata = [stats.SeedRates(tuple(r["success"]), r.get("episodes")) for r in members]
        low, high = stats.interval(strata)
        pooled.append({"pair": pair, "value": "pooled", "experiment": ", ".join(r["experiment"] for r in members),
                       "method": method, "success_mean": stats.point(strata), "ci95": [low, high],
                       "points": len(members), "seeds": sum(len(r["success"]) for r in members),
                       **{key: _mean_of(members, key) for key in ("label_accuracy", "reward_oracle_accuracy", "reward_return_pearson")}})
    return pooled


def _mean_of(rows: list[dict], key: str) -> float | None:
    values = [r[key] for r in rows if r.get(key) is not None]
    return sum(values) / len(values) if values else None


def _pct(value) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{100 * value:.1f}"


def _success(row: dict) -> str:
    if row.get("missing"):
        return "not run"
    if row["success_mean"] is None:
        return "–"
    if "ci95" in row:  # a pooled row: its interval over the points' seeds
        points = f"{row['points']} point{'s' if row['points'] != 1 else ''}"
        return f"{_pct(row['success_mean'])} [{_pct(row['ci95'][0])}, {_pct(row['ci95'][1])}] ({points})"
    return f"{_pct(row['success_mean'])} ± {_pct(row['success_std'])}"


def paper_value(study: Study, paper: dict, pair: str, value, column: str) -> str:
    """The paper's number for a table cell, where the paper gives numbers (Tables 2 and 6)."""
    table = paper.get(study.paper_table or "", {}).get(pair, {}).get(str(value), {})
    entry = table.get(column)
    if entry is None:
        return ""
    return f"{entry[0]:.1f} ± {entry[1]:.1f}" if isinstance(entry, list) else f"{entry:.1f}"


def markdown(study: Study, rows: list[dict], paper: dict, budget: str) -> str:
    lines = [f"# {study.title}", "", f"Paper: {study.paper}. Axis: `{study.axis}`. {budget}", ""]
    if study.notes:
        lines += [study.notes, ""]
    has_paper = study.paper_table is not None
    header = ["pair", study.axis, "method", "success %", "label acc. %", "reward-model oracle acc. %", "reward/return Pearson"]
    header += ["paper success %", "paper CPA acc. %"] if has_paper else []
    lines += ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for row in rows:
        cells = [row["pair"], str(row["value"]), row["method"], _success(row), _pct(row.get("label_accuracy")),
                 _pct(row.get("reward_oracle_accuracy")),
                 "–" if row.get("reward_return_pearson") is None else f"{row['reward_return_pearson']:.2f}"]
        if has_paper:
            cells += [paper_value(study, paper, row["pair"], row["value"], "RPT+CPA"),
                      paper_value(study, paper, row["pair"], row["value"], "CPA_acc")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(study: Study, rows: list[dict], path) -> None:
    """Success against the axis value, one line per (pair, method), seed std as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    lines: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        if not row.get("missing") and row["success_mean"] is not None and row["value"] != "pooled":
            lines.setdefault((row["pair"], row["method"]), []).append(row)
    numeric = all(isinstance(p.value, (int, float)) for p in study.points)
    for (pair, method), points in lines.items():
        xs = [r["value"] if numeric else str(r["value"]) for r in points]
        ax.errorbar(xs, [100 * r["success_mean"] for r in points], yerr=[100 * (r["success_std"] or 0) for r in points],
                    marker="o", capsize=3, label=f"{pair} {method}")
    positive = numeric and all(p.value > 0 for p in study.points)
    if positive and max(p.value for p in study.points) / min(p.value for p in study.points) >= 100:
        ax.set_xscale("log")
    ax.set_xlabel(study.axis)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-5, 105)
    ax.set_title(f"{study.name} ({study.paper})")
    if lines:
        ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


SIMILARITY_MEASURES = ("reconstruction_error", "jsd", "latent_distance", "latent_distance_symmetric")


def _num(value, digits: int) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def similarity_markdown(study: Study, rows: list[dict]) -> str:
    pairs = [r for r in rows if "pair" in r]
    pearson = next((r["pearson"] for r in rows if "pearson" in r), {})
    lines = [f"# {study.title}", "", f"Paper: {study.paper}. {study.notes}", "",
             "| pair | reconstruction error | JSD | latent distance | latent distance (sym.) | CPA acc. % | paper RE | paper LD | paper CPA acc. % |",
             "|" + " --- |" * 9]
    for r in pairs:
        if not r.get("applicable", True):
            lines.append(f"| {r['pair']} | {r.get('reason', 'not applicable')} |" + " |" * 8)
            continue
        p = r.get("paper") or {}
        lines.append(f"| {r['pair']} | {_num(r.get('reconstruction_error'), 1)} | {_num(r.get('jsd'), 3)} | "
                     f"{_num(r.get('latent_distance'), 2)} | {_num(r.get('latent_distance_symmetric'), 2)} | "
                     f"{_pct(r.get('cpa_accuracy'))} | {_num(p.get('reconstruction_error'), 1)} | "
                     f"{_num(p.get('latent_distance'), 2)} | {_num(p.get('cpa_accuracy'), 1)} |")
    lines += ["", "Pearson r of CPA accuracy against each measure (paper: reconstruction error -0.43, latent distance -0.67):", ""]
    for measure in SIMILARITY_MEASURES:
        value = pearson.get(measure)
        value = value.get("r", value) if isinstance(value, dict) else value
        lines.append(f"- {measure}: {value if isinstance(value, str) else _num(value, 3)}")
    return "\n".join(lines) + "\n"


def similarity_plot(rows: list[dict], path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = [r for r in rows if r.get("applicable", True) and r.get("cpa_accuracy") is not None and "pair" in r]
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for ax, measure in zip(axes, ("reconstruction_error", "latent_distance")):
        ax.scatter([r[measure] for r in pairs], [100 * r["cpa_accuracy"] for r in pairs])
        for r in pairs:
            ax.annotate(r["pair"], (r[measure], 100 * r["cpa_accuracy"]), fontsize=6)
        ax.set_xlabel(measure)
        ax.set_ylabel("CPA accuracy (%)")
    fig.tight_layout()
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def write_report(study: Study, rows: list[dict], paper: dict, budget: str, out_dir) -> list:
    """reports/studies/<study>.{md,json,png}."""
    from pathlib import Path

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md, js, png = (out_dir / f"{study.name}{ext}" for ext in (".md", ".json", ".png"))
    if study.name == "task-similarity":
        atomic_write_text(md, similarity_markdown(study, rows))
        similarity_plot(rows, png)
    else:
        atomic_write_text(md, markdown(study, rows, paper, budget))
        plot(study, rows, png)
    atomic_write_text(js, json.dumps({"study": study.name, "axis": study.axis, "rows": rows}, indent=2))
    return [md, js, png]
