"""Few-seed aggregates: IQM, probability of improvement, stratified bootstrap intervals."""

from __future__ import annotations

import numpy as np
import pytest

from terl_wrappers.analysis import bootstrap as bs
from terl_wrappers.analysis.stats import holm, welch_p_greater


def test_iqm_is_robust_to_one_failed_seed_where_the_mean_is_not():
    scores = [900.0, 910.0, 920.0, 930.0, 940.0, 950.0, 960.0, 20.0]
    assert bs.iqm(scores) == pytest.approx(np.mean([910, 920, 930, 940]))
    assert np.mean(scores) < 830


def test_probability_of_improvement_counts_wins_and_half_ties():
    assert bs.probability_of_improvement([5.0, 6.0], [1.0, 2.0]) == 1.0
    assert bs.probability_of_improvement([1.0, 2.0], [5.0, 6.0]) == 0.0
    assert bs.probability_of_improvement([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]) == 0.5


def test_stratified_bootstrap_resamples_within_groups_and_is_reproducible():
    rng = np.random.default_rng(1)
    better = [rng.normal(1.0, 0.2, 10), rng.normal(5.0, 0.2, 10)]
    worse = [rng.normal(0.0, 0.2, 10), rng.normal(4.0, 0.2, 10)]
    estimate, low, high = bs.probability_of_improvement_ci(better, worse)
    assert estimate == 1.0 and low == 1.0 and high == 1.0
    first = bs.iqm_ci(better, seed=3)
    assert bs.iqm_ci(better, seed=3) == first and bs.iqm_ci(better, seed=4) != first
    assert first[1] < first[0] < first[2]
    # Stratified: task 2's scores (around 5) are never drawn into task 1's group, so the
    # per-task means of every resample stay apart.
    spread = bs.stratified_bootstrap_ci([better], lambda g: float(g[1].mean() - g[0].mean()))
    assert 3.5 < spread[1] <= spread[2] < 4.5


def test_bootstrap_refuses_fewer_than_five_seeds_unless_told():
    three = [[1.0, 2.0, 3.0]]
    with pytest.raises(ValueError, match=r"only 3 run\(s\).*at least 5"):
        bs.iqm_ci(three)
    estimate, low, high = bs.iqm_ci(three, allow_few_seeds=True)
    assert low <= estimate <= high
    with pytest.raises(ValueError, match="NaN or inf"):
        bs.iqm_ci([[1.0, np.nan, 2.0, 3.0, 4.0]])
    with pytest.raises(ValueError, match="reps must be an int >= 100"):
        bs.iqm_ci([np.arange(6.0)], reps=10)


def test_bootstrap_intervals_at_three_seeds_are_far_narrower_than_students_t():
    # The measured reason for the refusal above: about 0.38 of t's width at 3 seeds.
    assert bs.t_interval_width_ratio(3, reps=400) < 0.5
    assert bs.t_interval_width_ratio(10, reps=400) > 0.7


def test_welch_one_sided_p_and_holm_match_their_definitions():
    scipy_stats = pytest.importorskip("scipy.stats")
    a, b = [3.0, 4.0, 5.5, 4.2], [1.0, 2.0, 3.2, 2.5]
    expected = scipy_stats.ttest_ind(a, b, equal_var=False, alternative="greater").pvalue
    assert welch_p_greater(a, b) == pytest.approx(expected)
    # A margin shifts the null: mean(a) - mean(b) <= 1 is tested as a - 1 against b.
    shifted = scipy_stats.ttest_ind(np.array(a) - 1, b, equal_var=False, alternative="greater")
    assert welch_p_greater(a, b, margin=1.0) == pytest.approx(shifted.pvalue)
    assert np.isnan(welch_p_greater([1.0], b))
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, float("nan"), 0.01]) == pytest.approx([0.5, float("nan"), 0.02], nan_ok=True)


def write_robustness(path, returns: dict[str, list[float]]) -> None:
    rows = ["run,task,method,seed,perturbation,level,episode,return,length"]
    for method, values in returns.items():
        for seed, value in enumerate(values, start=1):
            run = f"walker-walk__{method}__seed{seed}"
            rows += [f"{run},walker-walk,{method},{seed},none,0.0,{e},{value},1000" for e in (0, 1)]
    path.write_text("\n".join(rows) + "\n")


def test_terl_compare_bootstrap_adds_iqm_and_probability_of_improvement(tmp_path, capsys):
    from terl_wrappers.cli import main

    csv = tmp_path / "robustness.csv"
    write_robustness(csv, {"a": [900, 910, 920, 930, 20], "b": [800, 810, 820, 830, 840]})
    assert main(["compare", "--robustness", str(csv), "--method", "a", "--baseline", "b",
                 "--bootstrap"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    (line,) = [x for x in out.splitlines() if x.startswith("| Walker Walk |") and "IQM" not in x
               and x.count("[") == 3]  # fmt: skip
    # a's IQM trims its failed seed (20) and its best: the mean of 900, 910, 920 (5 runs, one
    # cut at each end); b's is 820. A run of a beats one of b in 20 of 25 pairs.
    cells = [c.strip() for c in line.split("|")]
    assert cells[5].startswith("910 [") and cells[6].startswith("820 [")
    assert cells[7].startswith("0.80 [")

    write_robustness(csv, {"a": [900, 910, 920], "b": [800, 810, 820]})
    argv = ["compare", "--robustness", str(csv), "--method", "a", "--baseline", "b", "--bootstrap"]
    assert main(argv) == 2
    assert "--allow-few-seeds" in capsys.readouterr().err
    assert main([*argv, "--allow-few-seeds"]) == 0
    assert "understate the uncertainty" in capsys.readouterr().err
