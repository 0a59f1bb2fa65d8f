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
