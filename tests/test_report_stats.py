"""The report's statistics (pipeline/stats.py) on cases with known answers, and `pearl report`'s
reports/results.json and marks on the metrics files the stages write."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from pipeline import stats
from pipeline.stats import SeedRates


@pytest.mark.parametrize("rates, episodes", [((0.5,) * 5, None), ((0.0,) * 5, 50), ((1.0,) * 5, 50), ((0.3, 0.3), None)])
def test_identical_seeds_give_a_zero_width_interval_at_their_value(rates, episodes):
    for statistic in (stats.mean, stats.iqm):
        assert stats.interval([SeedRates(rates, episodes)], statistic) == pytest.approx((rates[0], rates[0]))


def test_the_episodes_inside_each_seed_widen_an_interval_that_seeds_alone_would_close():
    """Five seeds at 50% over 20 episodes each: seed resampling alone gives [0.5, 0.5]; with the
    episodes, the spread of the mean of 100 fair coin flips, 1.96 * 0.05 either side."""
    low, high = stats.interval([SeedRates((0.5,) * 5, 20)])
    assert low == pytest.approx(0.5 - 1.96 * 0.05, abs=0.015) and high == pytest.approx(0.5 + 1.96 * 0.05, abs=0.015)


def test_bootstrap_interval_of_a_two_point_distribution_matches_the_normal_interval():
    """400 seeds, 100 of them at 1 and the rest at 0: mean 0.25, standard error sqrt(0.25 * 0.75 / 400)."""
    rates = (1.0,) * 100 + (0.0,) * 300
    se = math.sqrt(0.25 * 0.75 / 400)
    low, high = stats.interval([SeedRates(rates)])
    assert low == pytest.approx(0.25 - 1.96 * se, abs=0.005) and high == pytest.approx(0.25 + 1.96 * se, abs=0.005)


def test_mean_and_interquartile_mean_of_known_sets():
    assert stats.point([SeedRates((0.0, 1.0, 1.0, 1.0))]) == 0.75
    assert stats.point([SeedRates((0.0, 1.0, 1.0, 1.0))], stats.iqm) == 1.0  # the middle half: two 1s
    assert stats.point([SeedRates((0.0, 0.0, 1.0, 1.0))], stats.iqm) == 0.5
    assert stats.point([SeedRates((0.0, 0.2, 0.4, 0.6, 1.0))], stats.iqm) == pytest.approx(0.4)  # 5 seeds: middle 3
    assert stats.point([SeedRates(tuple(map(float, range(8))))], stats.iqm) == 3.5  # 8 seeds: 2..5


def test_the_bootstrap_is_stratified_and_seeded():
    """Strata resample separately: one all-0 and one all-1 stratum pool to exactly 0.5 in every
    resample, where a pooled bootstrap would spread; and the same inputs give the same interval."""
    strata = [SeedRates((0.0,) * 4), SeedRates((1.0,) * 4)]
    assert stats.interval(strata) == (0.5, 0.5)
    assert stats.interval([SeedRates((0.0,) * 4 + (1.0,) * 4)])[1] - stats.interval([SeedRates((0.0,) * 4 + (1.0,) * 4)])[0] > 0.3
    noisy = [SeedRates((0.2, 0.5, 0.9), 10)]
    assert stats.interval(noisy) == stats.interval(noisy) != stats.interval(noisy, seed=1)


def test_probability_of_improvement():
    assert stats.probability_of_improvement([0.8, 0.9, 1.0], [0.1, 0.2]) == 1.0
    assert stats.probability_of_improvement([0.1, 0.2], [0.8, 0.9, 1.0]) == 0.0
    assert stats.probability_of_improvement([0.3, 0.6], [0.3, 0.6]) == 0.5
    assert stats.probability_of_improvement([0.2, 0.6], [0.4]) == 0.5
    assert stats.probability_of_improvement([0.4, 0.6], [0.4]) == 0.75  # a tie counts half


def test_disjoint_intervals():
    assert stats.disjoint((0.6, 0.9), (0.1, 0.5)) and stats.disjoint((0.1, 0.5), (0.6, 0.9))
    assert not stats.disjoint((0.4, 0.9), (0.1, 0.5))


def test_spearman_p_values_are_exact_and_the_verdict_says_when_few_cells_cannot_separate():
    four = stats.spearman([0.5, 0.6, 0.7, 0.8], [0.1, 0.3, 0.2 + 0.2, 0.9])
    assert four.rho == pytest.approx(1.0) and four.p_value == pytest.approx(2 / 24)  # the least p of 4 points
    assert "cannot separate" in four.verdict("label quality", "success")
    # one adjacent swap in 6: rho = 1 - 6 * 2 / (6 * 35); orderings as close or closer: the identity
    # and the 5 adjacent swaps, 6 of 720 on each side
    six = stats.spearman(range(6), [0.0, 0.1, 0.2, 0.3, 0.5, 0.4])
    assert six.rho == pytest.approx(1 - 12 / 210) and six.p_value == pytest.approx(2 * 6 / 720)
    assert "success follows label quality" in six.verdict("label quality", "success")
    against = stats.spearman(range(6), [0.5, 0.4, 0.3, 0.2, 0.1, 0.0])
    assert against.rho == pytest.approx(-1.0) and "runs against" in against.verdict("label quality", "success")
    assert stats.spearman([0.5, 0.6, 0.7], [0.4, 0.4, 0.4]).rho is None  # success constant: no ranking
    assert stats.spearman([0.5, 0.6], [0.1, 0.2]).rho is None


def _write(path, record) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))


def test_report_writes_results_json_and_marks_cells_disjoint_from_the_control(tmp_path, monkeypatch):
    """The quick profile's four cells and control, from metrics files as the stages write them:
    PT dominates the control (†), PT+Sim overlaps it, RPT+CPA lies below it (‡)."""
    from typer.testing import CliRunner

    from stages.cli import app
    from tests.conftest import tiny_params

    monkeypatch.chdir(tmp_path)
    reports = tmp_path / "reports"
    pair, prefix = "faucet-close->window-open", "faucet-close-window-open"
    success = {"scripted-pt": [0.9, 0.95, 1.0, 0.9, 0.95], "similarity-pt": [0.1, 0.9, 0.5, 0.3, 0.7],
               "cpa-pt": [0.6, 0.7, 0.8, 0.6, 0.7], "cpa-rpt": [0.0, 0.0, 0.05, 0.0, 0.0]}
    reward_accuracy = {"scripted-pt": 0.9, "similarity-pt": 0.55, "cpa-pt": 0.7, "cpa-rpt": 0.5}
    separation = {"scripted-pt": 0.7, "similarity-pt": 0.6, "cpa-pt": 0.5, "cpa-rpt": 0.3}  # ranks 4, 3, 2, 1; success 4, 2, 3, 1
    for run, rates in success.items():
        _write(reports / f"eval/{prefix}-{run}.json", {"run": f"{prefix}-{run}", "success": rates, "episodes_per_seed": 20})
        _write(reports / f"rewards/{prefix}-{run}.json", {"oracle_accuracy_all_pairs": reward_accuracy[run],
                                                           "success_separation": separation[run]})
    _write(reports / "eval/control-window-open.json", {"success": [0.3, 0.35, 0.4, 0.3, 0.35], "episodes_per_seed": 20})
    _write(reports / "eval/ground-truth-window-open.json", {"success": [0.7, 0.8, 0.9, 0.8, 0.7], "episodes_per_seed": 20})
    for method, accuracy in (("scripted", 1.0), ("similarity", 0.6), ("cpa", 0.58)):
        _write(reports / f"labels/{prefix}-{method}.json", {"num_labels": 100, "accuracy": accuracy, "fraction_ones": 0.5})
    _write(tmp_path / "paper.json", {"table1_main": {"rows": {}}})
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(tiny_params()))

    result = CliRunner().invoke(app, ["report", "--reports", "reports", "--paper", "paper.json", "--out", "reports/results.md",
                                      "--json", "reports/results.json", "--params", str(params)])
    assert result.exit_code == 0, result.output

    record = json.loads((reports / "results.json").read_text())
    cells = {c["column"]: c for c in record["cells"]}
    reference = "Ground truth (reference)"
    assert record["profile"] == "quick" and set(cells) == {"PT", "PT+Sim", "PT+CPA", "RPT+CPA", reference, "Control (no labels)"}
    assert {c: cells[c]["kind"] for c in cells} == {"PT": "oracle", "PT+Sim": "baseline", "PT+CPA": "transfer",
                                                     "RPT+CPA": "transfer", reference: "reference", "Control (no labels)": "control"}
    assert [c["column"] for c in record["cells"]][-2:] == [reference, "Control (no labels)"]
    assert cells[reference]["run"] == "ground-truth-window-open" and cells[reference]["versus_control"] == "above"
    assert cells[reference]["reward_oracle_accuracy"] is None  # no reward model: not in the Spearman line below
    pt = cells["PT"]
    assert pt["pair"] == pair and pt["seeds"] == 5 and pt["success_mean"] == pytest.approx(0.94)
    assert pt["success_iqm"] == pytest.approx((0.9 + 0.95 + 0.95) / 3) and pt["ci95"][0] <= 0.94 <= pt["ci95"][1]
    assert pt["reward_oracle_accuracy"] == 0.9 and pt["label_accuracy"] == 1.0
    assert pt["prob_improvement_over_control"] == 1.0 and cells["RPT+CPA"]["prob_improvement_over_control"] == 0.0
    assert [cells[c]["versus_control"] for c in ("PT", "PT+Sim", "RPT+CPA")] == ["above", None, "below"]
    assert cells["Control (no labels)"]["reward_oracle_accuracy"] is None and cells["Control (no labels)"]["label_accuracy"] is None
    (spearman,) = record["spearman_reward_accuracy_vs_success"]
    assert spearman["cells"] == 4 and spearman["rho"] == pytest.approx(1.0) and "cannot separate" in spearman["verdict"]
    assert pt["reward_success_separation"] == 0.7 and cells[reference]["reward_success_separation"] is None
    (by_separation,) = record["spearman_success_separation_vs_success"]
    assert by_separation["cells"] == 4 and by_separation["rho"] == pytest.approx(1 - 6 * 2 / (4 * 15))  # two ranks swapped

    text = (reports / "results.md").read_text()
    table1 = next(line for line in text.splitlines() if line.startswith(f"| {pair} |"))
    assert "94.0 ± 3.7† (—)" in table1 and "50.0 ± 28.3 (—)" in table1 and "1.0 ± 2.0‡ (—)" in table1
    assert "78.0 ± 7.5† (—)" in table1  # the reference, above the control
    assert "† (‡): the cell's 95% interval lies wholly above (below) the control's" in text
    assert "Spearman ρ = 1.00 over 4 cells, p = 0.083" in text and "Caution" not in text  # 5 seeds each
    assert "Spearman ρ = 0.80 over 4 cells" in text and "the reward's success separation" in text
    pt_row = next(line for line in text.splitlines() if line.startswith(f"| {pair} | PT† |"))
    assert "| 90.0 | 70.0 | 100.0 |" in pt_row  # oracle acc., success separation, label acc.


def test_the_interval_covers_at_least_95_percent_when_seeds_differ_by_episode_noise_alone():
    """The inner (episode) level makes the interval conservative there: simulated cells of 5 seeds
    x 50 episodes, every seed's true rate 0.5."""
    rng = np.random.default_rng(0)
    cells = [tuple(rng.binomial(50, 0.5, size=5) / 50) for _ in range(200)]
    covered = [low <= 0.5 <= high for low, high in (stats.interval([SeedRates(c, 50)], resamples=1000, seed=i) for i, c in enumerate(cells))]
    assert np.mean(covered) >= 0.95


@pytest.mark.parametrize("rates, episodes, message", [((), None, "no seeds"), ((0.5, 1.2), 50, r"in \[0, 1\]"),
                                                      ((0.5, float("nan")), None, "must be finite"),
                                                      ((0.5,), 0, "episodes must be >= 1")])
def test_seed_rates_refuse_what_no_bootstrap_can_read(rates, episodes, message):
    with pytest.raises(ValueError, match=message):
        SeedRates(rates, episodes)


def test_every_label_method_gets_its_own_column_name():
    from pipeline.labels import registry
    from pipeline.report import column_for

    assert column_for("mixed", "rpt", "iql") == "RPT+CPA+oracle" != column_for("cpa", "rpt", "iql")
    assert column_for("scripted", "rpt", "iql") == "RPT"  # an empty column part adds no "+"
    assert column_for("few_shot_oracle", "pt", "iql") == "PT (oracle only)"
    names = [column_for(m, "rpt", "iql") for m in registry.names()]
    assert len(set(names)) == len(names)  # the report keys cells on (pair, column name)


def test_an_extra_run_on_a_columns_pair_gets_its_own_row_name():
    from pipeline.report import table_entries
    from tests.conftest import tiny_config

    run = {"source": "faucet-close", "target": "window-open", "labels": "cpa", "reward": "rpt", "policy": "iql", "seeds": 5}
    entries = table_entries(tiny_config(runs={"five-seeds": run}))
    names = {(pair, column) for _, pair, column in entries}
    assert len(names) == len(entries)  # no cell hides another
    assert ("faucet-close->window-open", "RPT+CPA") in names
    assert ("faucet-close->window-open", "RPT+CPA (five-seeds)") in names
