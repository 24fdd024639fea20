"""The results report: the paper's Table 1 layout with our numbers beside the paper's, and per cell
the statistics of pipeline/stats.py (95% intervals over seeds, IQM, probability of improvement
over the label-free control, the Spearman correlation of success with reward-model accuracy).

Inputs are the small metrics files the stages write (reports/eval/<run>.json,
reports/rewards/<run>.json, reports/labels/<pair>-<method>.json) and the paper's numbers kept as
data in reports/paper_results.json (transcribed from the paper, see its ``_about``). Outputs:
reports/results.md for readers, reports/results.json (the same numbers) for machines.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline import stats
from pipeline.atomic import atomic_file
from pipeline.labels import registry
from pipeline.reward import registry as reward_registry

# (label method, reward model, policy algorithm) -> the paper's column name
METHOD_COLUMNS = {
    ("scripted", "pt", "iql"): "PT",
    ("scripted", "pt_semi", "iql"): "PT+Semi",
    ("scripted", "none", "ipl"): "IPL",
    ("similarity", "pt", "iql"): "PT+Sim",
    ("cpa", "pt", "iql"): "PT+CPA",
    ("cpa", "rpt", "iql"): "RPT+CPA",
    ("cpa", "none", "ipl"): "IPL+CPA",
    ("cpa_rank", "pt", "iql"): "PT+CPA-rank",
    ("cpa_rank", "rpt", "iql"): "RPT+CPA-rank",
    ("random_prior", "pt", "iql"): "PT+RandPrior",
}
CONTROL_COLUMN = "Control (no labels)"
GROUND_TRUTH_COLUMN = "Ground truth (reference)"
COLUMN_ORDER = ["PT", "PT+Semi", "IPL", "PT+Sim", "PT+RandPrior", "PT+CPA", "RPT+CPA", "IPL+CPA", "PT+CPA-rank",
                "RPT+CPA-rank", GROUND_TRUTH_COLUMN, CONTROL_COLUMN]


@dataclass(frozen=True)
class RunResult:
    pair: str  # "<source>-><target>"
    column: str
    success: list[float]  # per seed, in [0, 1]
    run: str = ""
    kind: str = ""  # oracle | transfer | baseline (the label method's, pipeline/labels/registry.py) | reference | control
    episodes: int | None = None  # evaluation episodes behind each seed's rate
    reward_oracle_accuracy: float | None = None  # the reward model's, on all pairs (no reward model: None)
    reward_success_separation: float | None = None  # its ensemble reward's (pipeline/reward/metrics.py)
    label_accuracy: float | None = None  # the label set's, against the scripted oracle

    @property
    def mean(self) -> float:
        return sum(self.success) / len(self.success)

    @property
    def std(self) -> float:
        m = self.mean
        return math.sqrt(sum((s - m) ** 2 for s in self.success) / len(self.success))

    @property
    def seed_rates(self) -> stats.SeedRates:
        return stats.SeedRates(tuple(self.success), self.episodes)


def column_for(labels: str, reward: str, policy: str) -> str:
    if labels not in registry.METHODS:
        return METHOD_COLUMNS.get((labels, reward, policy), f"{reward}+{labels}")
    title, part = reward_registry.title(reward), registry.get(labels).column
    joined = title if not part else title + (part if part.startswith(" ") else f"+{part}")
    return METHOD_COLUMNS.get((labels, reward, policy), joined)


def read_json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def _cell(mean: float | None, std: float | None) -> str:
    return "—" if mean is None else f"{mean:.1f} ± {std:.1f}"


def _paper_cell(paper_row: dict, column: str) -> str:
    value = paper_row.get(column) if paper_row else None
    return "—" if value is None else f"{value[0]:.1f} ± {value[1]:.1f}"


def results_table(
    results: list[RunResult], cpa_accuracy: dict[str, float], paper: dict[str, Any],
    not_applicable: dict[tuple[str, str], str] | None = None, cell_stats: dict[tuple[str, str], CellStats] | None = None,
) -> str:
    """Markdown table: one row per pair, each cell `ours (paper)`, success in percent, marked where
    its interval is disjoint from the control's; the average row's interval stratifies by pair."""
    rows_paper = paper["table1_main"]["rows"]
    present = {r.column for r in results} | {column for _, column in (not_applicable or {})}  # n/a cells show their reason
    columns = [c for c in COLUMN_ORDER if c in present] + sorted(present - set(COLUMN_ORDER))
    pairs = sorted({r.pair for r in results} | set(cpa_accuracy) | {pair for pair, _ in (not_applicable or {})})
    header = "| pair | " + " | ".join(columns) + " | CPA acc. |"
    lines = [header, "|" + " --- |" * (len(columns) + 2)]
    by_key = {(r.pair, r.column): r for r in results}
    strata: dict[str, list[stats.SeedRates]] = {c: [] for c in columns}
    for pair in pairs:
        paper_row = rows_paper.get(pair, {})
        cells = []
        for column in columns:
            run = by_key.get((pair, column))
            ours = _cell(100 * run.mean, 100 * run.std) if run else "—"
            if run and cell_stats and (pair, column) in cell_stats:
                ours += CONTROL_MARKS.get(cell_stats[(pair, column)].versus_control, "")
            if not run and (pair, column) in (not_applicable or {}):
                ours = f"n/a: {not_applicable[(pair, column)]}"
            if run:
                strata[column].append(run.seed_rates)
            cells.append(f"{ours} ({_paper_cell(paper_row, column)})")
        acc = cpa_accuracy.get(pair)
        paper_acc = paper_row.get("CPA_acc")
        acc_cell = ("—" if acc is None else f"{100 * acc:.1f}") + (f" ({paper_acc:.1f})" if paper_acc else "")
        lines.append(f"| {pair} | " + " | ".join(cells) + f" | {acc_cell} |")
    averages = ["—" if not v else f"{100 * stats.point(v):.1f} {_percent_interval(stats.interval(v))}"
                for v in (strata[c] for c in columns)]
    lines.append("| average (ours) | " + " | ".join(averages) + " | |")
    return "\n".join(lines)


CONTROL_MARKS = {"above": "†", "below": "‡"}
MARKS_EXPLAINED = ("† (‡): the cell's 95% interval lies wholly above (below) the control's on its pair; "
                   "unmarked cells overlap it")


@dataclass(frozen=True)
class CellStats:
    result: RunResult
    iqm: float
    ci95: tuple[float, float]  # of the mean over seeds
    ci95_iqm: tuple[float, float]
    prob_improvement: float | None  # over its pair's control (None: the control itself, or no control)
    versus_control: str  # "above" | "below": ci95 is disjoint from the control's; "" otherwise


def cell_statistics(results: list[RunResult]) -> dict[tuple[str, str], CellStats]:
    """(pair, column) -> the cell's intervals and its standing against the control of its pair."""
    intervals = {(r.pair, r.column): stats.interval([r.seed_rates]) for r in results}
    controls = {r.pair: r for r in results if r.column == CONTROL_COLUMN}
    cells = {}
    for r in results:
        ci = intervals[(r.pair, r.column)]
        control = controls.get(r.pair) if r.column != CONTROL_COLUMN else None
        side = ""
        if control and stats.disjoint(ci, control_ci := intervals[(r.pair, CONTROL_COLUMN)]):
            side = "above" if ci[0] > control_ci[1] else "below"
        cells[(r.pair, r.column)] = CellStats(
            r, stats.point([r.seed_rates], stats.iqm), ci, stats.interval([r.seed_rates], stats.iqm),
            stats.probability_of_improvement(r.success, control.success) if control else None, side)
    return cells


def _ordered(cell_stats: dict[tuple[str, str], CellStats]) -> list[CellStats]:
    rank = {c: i for i, c in enumerate(COLUMN_ORDER)}
    return [cell_stats[k] for k in sorted(cell_stats, key=lambda k: (k[0], rank.get(k[1], len(rank)), k[1]))]


def _percent(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f}"


def _percent_interval(ci: tuple[float, float]) -> str:
    return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def rank_correlations(cell_stats: dict[tuple[str, str], CellStats],
                      measure: str = "reward_oracle_accuracy") -> dict[str, stats.RankCorrelation]:
    """Per pair: Spearman's rho between a reward-model measure of the cells (a ``RunResult`` field:
    oracle accuracy, or success separation) and mean success over the pair's cells; the control,
    the ground-truth reference and IPL cells (no reward model) are left out."""
    by_pair: dict[str, list[CellStats]] = {}
    for cell in _ordered(cell_stats):
        if cell.result.kind != "control" and getattr(cell.result, measure) is not None:
            by_pair.setdefault(cell.result.pair, []).append(cell)
    return {pair: stats.spearman([getattr(c.result, measure) for c in cells], [c.result.mean for c in cells])
            for pair, cells in by_pair.items()}


LABEL_QUALITY = "label quality (reward-model oracle accuracy)"
SEPARATION = "the reward's success separation"


def _correlation_line(pair: str, corr: stats.RankCorrelation, measure: str = LABEL_QUALITY) -> str:
    rho = "—" if corr.rho is None else f"{corr.rho:.2f}"
    p = "" if corr.p_value is None else f", p = {corr.p_value:.3f}"
    return f"- {pair}: Spearman ρ = {rho} over {corr.n} cells{p}: {corr.verdict(measure, 'success')}."


def statistics_section(cell_stats: dict[tuple[str, str], CellStats], correlations: dict[str, stats.RankCorrelation],
                       separations: dict[str, stats.RankCorrelation]) -> str:
    lines = [
        f"Per cell over its seeds, in percent: mean and interquartile mean (IQM, the mean of the middle half "
        f"of the seeds), the 95% interval of the mean from {stats.RESAMPLES} bootstrap resamples (seeds drawn "
        "with replacement, and within each drawn seed its evaluation episodes; pipeline/stats.py), and "
        "P(> control): the probability that a seed of the cell beats a seed of the control on its pair "
        "(ties count half; 1: every seed beats every control seed, 0.5: no difference). The interval is "
        "nominal: simulated at 5 seeds of 50 episodes it covers 87-93% when training spreads the seeds' "
        "rates (sd 0.1-0.2), 98.5% when only episode noise does (pipeline/stats.py). "
        f"{MARKS_EXPLAINED}. The average row of Table 1 gives its interval from the same bootstrap "
        "stratified by pair. reports/results.json holds these numbers as fractions.",
        "",
        "| pair | column | kind | seeds × episodes | mean | IQM | 95% interval | P(> control) | reward-model oracle acc. | success separation | label acc. |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for cell in _ordered(cell_stats):
        r = cell.result
        p_better = "—" if cell.prob_improvement is None else f"{cell.prob_improvement:.2f}"
        lines.append(
            f"| {r.pair} | {r.column}{CONTROL_MARKS.get(cell.versus_control, '')} | {r.kind} | {len(r.success)} × {r.episodes or '?'} | "
            f"{_percent(r.mean)} | {_percent(cell.iqm)} | {_percent_interval(cell.ci95)} | {p_better} | "
            f"{_percent(r.reward_oracle_accuracy)} | {_percent(r.reward_success_separation)} | {_percent(r.label_accuracy)} |")
    few = sorted({len(c.result.success) for c in cell_stats.values() if len(c.result.success) < stats.FEW_SEEDS})
    if few:
        lines += ["", f"Caution: cells with {' or '.join(map(str, few))} seeds. A bootstrap over fewer than "
                  f"{stats.FEW_SEEDS} seeds cannot reach past the seeds' own range (plus episode noise) and covers "
                  "less than 95%: read these intervals and marks as indications only."]
    lines += ["", "Does success follow label quality? Spearman's rank correlation, across the cells of a pair "
              "that train a reward model (the control, the ground-truth reference and IPL cells have none), between the reward model's "
              "oracle accuracy on all segment pairs and mean success; p from an exact permutation test "
              "(all orderings, up to 7 cells), two-sided:", ""]
    lines += [_correlation_line(pair, corr) for pair, corr in correlations.items()] or ["- no pair has a cell with a reward model."]
    if separations:
        lines += ["", "Does success follow the reward's success separation? The same test on the probability that the "
                  "reward IQL trains on (the ensemble's mean) is higher at a step before the first success of an episode "
                  "that succeeds than at a step of an episode that never succeeds (pipeline/reward/metrics.py). A "
                  "diagnostic found after the fact on the quick pair, where it tracked success across 14 reward "
                  "stores and oracle accuracy did not (README: Results); it uses the success flags, as oracle "
                  "accuracy uses the true returns:", ""]
        lines += [_correlation_line(pair, corr, SEPARATION) for pair, corr in separations.items()]
    return "\n".join(lines)


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(float(value), 6)


def results_record(cfg, cell_stats: dict[tuple[str, str], CellStats], correlations: dict[str, stats.RankCorrelation],
                   separations: dict[str, stats.RankCorrelation]) -> dict[str, Any]:
    """reports/results.json: every cell's numbers (success as a fraction in [0, 1])."""
    cells = []
    for cell in _ordered(cell_stats):
        r = cell.result
        cells.append({
            "pair": r.pair, "column": r.column, "kind": r.kind, "run": r.run, "seeds": len(r.success),
            "episodes_per_seed": r.episodes, "success_per_seed": [_rounded(s) for s in r.success],
            "success_mean": _rounded(r.mean), "success_std": _rounded(r.std), "success_iqm": _rounded(cell.iqm),
            "ci95": [_rounded(x) for x in cell.ci95], "ci95_iqm": [_rounded(x) for x in cell.ci95_iqm],
            "prob_improvement_over_control": _rounded(cell.prob_improvement), "versus_control": cell.versus_control or None,
            "reward_oracle_accuracy": _rounded(r.reward_oracle_accuracy),
            "reward_success_separation": _rounded(r.reward_success_separation), "label_accuracy": _rounded(r.label_accuracy),
        })

    def spearman_rows(corrs: dict[str, stats.RankCorrelation], measure: str) -> list[dict[str, Any]]:
        return [{"pair": pair, "cells": corr.n, "rho": _rounded(corr.rho), "p_value": _rounded(corr.p_value),
                 "verdict": corr.verdict(measure, "success")} for pair, corr in corrs.items()]

    spearman = spearman_rows(correlations, LABEL_QUALITY)
    # flat numbers by run name: what `dvc metrics show/diff` and `dvc exp show` display (they skip lists)
    by_run = {c["run"]: {"success_mean": c["success_mean"], "success_iqm": c["success_iqm"], "ci95_low": c["ci95"][0],
                         "ci95_high": c["ci95"][1], "prob_improvement_over_control": c["prob_improvement_over_control"]}
              for c in cells}
    return {"profile": cfg.profile,
            "about": "success as a fraction; ci95: 95% bootstrap interval of success_mean over seeds (pipeline/stats.py); "
                     "kind: oracle | transfer | baseline (the cell's label method), reference (IQL on the task's own "
                     "reward) or control (IQL on a constant reward)",
            "cells": cells, "spearman_reward_accuracy_vs_success": spearman,
            "spearman_success_separation_vs_success": spearman_rows(separations, SEPARATION), "by_run": by_run}


def control_run_name(target: str) -> str:
    """The label-free control (IQL on a constant reward) of a target task."""
    return f"control-{target}"


def ground_truth_run_name(target: str) -> str:
    """The ground-truth reference (IQL on the task's own reward) of a target task."""
    return f"ground-truth-{target}"


# the per-target runs beside the cells, by column -> (kind, run name): the label-free control (IQL on
# a constant reward, the floor) and IQL on the task's own reward (the reference: a perfect reward model)
REFERENCES = {GROUND_TRUTH_COLUMN: ("reference", ground_truth_run_name), CONTROL_COLUMN: ("control", control_run_name)}


def reference_run_names(cfg) -> list[str]:
    """The ground-truth and control runs of every target, as the stages name them."""
    return [run_name(t) for t in sorted(set(cfg.targets)) for _, run_name in REFERENCES.values()]


def table_entries(cfg) -> list[tuple[str, str, str]]:
    """(run name, "<source>-><target>", column) of every cell, and of the ground-truth reference and
    the control on each cell's pair (one run per target, shown on each of its pairs). An extra run that
    renders to a column its pair has already is shown as "<column> (<run name>)": cells are keyed on
    (pair, column), and one must not hide the other."""
    cells = cfg.cells()
    named, taken = [], set()
    for name, run in cells.items():  # the table's columns first, then the extra runs
        pair, column = f"{run.source}->{run.target}", column_for(run.labels, run.reward, run.policy)
        column = f"{column} ({name})" if (pair, column) in taken else column
        taken.add((pair, column))
        named.append((name, pair, column))
    for target in sorted({run.target for run in cells.values()}):
        for source in sorted({r.source for r in cells.values() if r.target == target}):
            named += [(run_name(target), f"{source}->{target}", column) for column, (_, run_name) in REFERENCES.items()]
    return named


def collect_results(cfg, reports: Path) -> tuple[list[RunResult], dict[str, float], list[str]]:
    """Read every cell's evaluation and every CPA label set's accuracy; list what is missing. A cell
    whose evaluation says ``applicable: false`` is neither (its label set gives the reason)."""
    results, missing = [], []
    all_runs = cfg.cells()
    for name, pair, column in table_entries(cfg):
        metrics = read_json(reports / "eval" / f"{name}.json")
        if metrics is None:
            missing.append(f"reports/eval/{name}.json")
        elif metrics.get("applicable", True):
            results.append(RunResult(pair=pair, column=column, success=[float(s) for s in metrics["success"]], run=name,
                                     episodes=metrics.get("episodes_per_seed"),
                                     **cell_quality(name, all_runs.get(name), reports, column)))
    accuracy = {}
    for run in all_runs.values():
        if run.labels == "cpa":
            label_metrics = read_json(reports / "labels" / f"{run.source}-{run.target}-cpa.json")
            if label_metrics is not None and label_metrics.get("applicable", True):
                accuracy[f"{run.source}->{run.target}"] = float(label_metrics["accuracy"])
    return results, accuracy, missing


def cell_quality(name: str, run, reports: Path, column: str) -> dict[str, Any]:
    """Kind, reward-model oracle accuracy and label accuracy of the cell ``name`` (``run`` None: the
    reference run of ``column``, which has no labels and no reward model)."""
    if run is None:
        return {"kind": REFERENCES[column][0]}
    reward = read_json(reports / "rewards" / f"{name}.json") or {}
    labels = read_json(reports / "labels" / f"{run.source}-{run.target}-{run.labels}.json") or {}
    return {"kind": registry.get(run.labels).kind,
            "reward_oracle_accuracy": reward.get("oracle_accuracy_all_pairs"),
            "reward_success_separation": reward.get("success_separation"),
            "label_accuracy": labels.get("accuracy") if labels.get("applicable", True) else None}


def not_applicable_cells(cfg, reports: Path) -> dict[tuple[str, str], str]:
    """(pair, column) -> reason, for the table's pairs whose label set of a method is not applicable
    (e.g. PT+Sim between tasks whose observation dimensions differ)."""
    pairs = {(r.source, r.target) for r in cfg.cells().values()}
    cells = {}
    for source, target in sorted(pairs):
        for labels in {labels for labels, _, _ in METHOD_COLUMNS}:  # each label file read once
            m = read_json(reports / "labels" / f"{source}-{target}-{labels}.json")
            if m is not None and m.get("applicable", True) is False:
                for column in (c for (l, _, _), c in METHOD_COLUMNS.items() if l == labels):
                    cells[(f"{source}->{target}", column)] = m.get("reason", "not applicable")
    return cells


def label_table(cfg, reports: Path) -> str:
    """Accuracy of every label set against the scripted oracle on the same pairs."""
    lines = ["| pair | method | labels | accuracy | ones | solver failures |", "| --- | --- | --- | --- | --- | --- |"]
    for source in cfg.sources:
        for target in cfg.targets:
            for method in cfg.labels.methods:
                m = read_json(reports / "labels" / f"{source}-{target}-{method}.json")
                if m is not None and m.get("applicable", True):
                    lines.append(
                        f"| {source}->{target} | {method} | {m['num_labels']} | {100 * m['accuracy']:.1f} | "
                        f"{100 * m['fraction_ones']:.0f}% | {m.get('solver_failures', 0)} |"
                    )
    return "\n".join(lines)


def plot_curves(cfg, reports: Path, out: Path) -> Path | None:
    """Mean success over seeds against IQL steps, one line per run, one panel per pair."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(cfg.cells()) + reference_run_names(cfg)
    curves = {n: read_json(reports / "curves" / f"{n}.json") for n in names}
    curves = {n: c for n, c in curves.items() if c}
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, rows in curves.items():
        ax.plot([r["step"] for r in rows], [100 * r["success_mean"] for r in rows], label=name, marker="o", ms=3)
    ax.set_xlabel("IQL gradient steps")
    ax.set_ylabel("success rate (%)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_file(out) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return out


def video_links(cfg, reports: Path) -> list[tuple[str, str]]:
    """(file name, link relative to the report) of each table entry's video, as its evaluation
    recorded it: the report reads reports/eval (a dep of its stage), never the untracked videos folder."""
    links = {}
    for name, _, _ in table_entries(cfg):
        video = (read_json(reports / "eval" / f"{name}.json") or {}).get("video")
        if video:
            path = Path(video["path"])  # relative to where both stages run: the repository root
            links[path.name] = Path(os.path.relpath(path, reports)).as_posix()
    return sorted(links.items())


def build_report(cfg, reports: Path, paper: dict[str, Any]) -> str:
    return build_outputs(cfg, reports, paper)[0]


def build_outputs(cfg, reports: Path, paper: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """The text of reports/results.md and the record of reports/results.json."""
    results, accuracy, missing = collect_results(cfg, reports)
    cell_stats = cell_statistics(results)
    correlations = rank_correlations(cell_stats)
    separations = rank_correlations(cell_stats, "reward_success_separation")
    curves_png = plot_curves(cfg, reports, reports / "plots" / "learning_curves.png")
    videos = video_links(cfg, reports)
    parts = [
        "# Results",
        "",
        f"Profile: **{cfg.profile}**. Success rate in percent, mean ± std over seeds "
        f"({cfg.eval.episodes} evaluation episodes per seed); each cell is `ours (paper)`. "
        f"{MARKS_EXPLAINED} (intervals, IQM and P(> control) under Statistics). "
        "The paper's numbers (Table 1) are from reports/paper_results.json; the paper used "
        "Meta-World v2 with PEBBLE target datasets, 5 seeds and 1M IQL steps, so quick-profile "
        "numbers are not comparable in scale.",
        "",
        results_table(results, accuracy, paper, not_applicable_cells(cfg, reports), cell_stats),
        "",
        "## Statistics",
        "",
        statistics_section(cell_stats, correlations, separations),
        "",
        "## Label sets",
        "",
        label_table(cfg, reports),
    ]
    task_similarity = reports / "task_similarity.md"
    if task_similarity.is_file():  # the task-similarity stage's table, under this report's heading
        body = task_similarity.read_text().split("\n", 1)[1].strip()
        parts += ["", "## Task similarity vs CPA accuracy (paper App. F.1)", "", body]
    if curves_png:
        parts += ["", "## Learning curves", "", f"![learning curves]({curves_png.relative_to(reports)})"]
    if videos:
        parts += ["", "## Videos", ""] + [f"- [{name}]({link})" for name, link in videos]
    if missing:
        parts += ["", "## Missing", ""] + [f"- {m} (stage not run)" for m in missing]
    return "\n".join(parts) + "\n", results_record(cfg, cell_stats, correlations, separations)
