"""Aggregates for few seeds: interquartile mean, probability of improvement, bootstrap intervals.

Agarwal et al. ("Deep RL at the edge of the statistical precipice", the ``rliable`` library)
recommend, beside means, the interquartile mean (IQM: the mean of the middle 50% of the runs'
scores, robust to one failed seed) and the probability of improvement (how often a run of one
method beats a run of the other), with percentile intervals from a *stratified* bootstrap: runs
are resampled with replacement within each (method, task) group, never across groups.

These are written here on NumPy and SciPy rather than by depending on ``rliable``: its last
release (1.2) pins ``arch<8``, fails to import with pandas 3 and is archived upstream, and the
three measures take a few lines each.

Bootstrap intervals are too narrow with few seeds: resampling 3 values can only produce 10
distinct means, and the intervals come out about 3 times narrower than Student's t. Below
:data:`MIN_BOOTSTRAP_SEEDS` runs per group the functions here refuse unless told otherwise.

Example:
    >>> round(iqm([0.0, 1.0, 2.0, 3.0, 100.0, 4.0, 5.0, 6.0]), 2)  # 100 is trimmed away
    3.5
    >>> probability_of_improvement([2.0, 3.0], [1.0, 2.0])  # 3 wins, 1 tie of 4 pairs
    0.875
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from terl_wrappers.analysis.stats import CONFIDENCE

#: Fewest runs per (method, task) group for a bootstrap interval to be trusted.
MIN_BOOTSTRAP_SEEDS = 5
#: Bootstrap resamples (rliable's default is 2000 for intervals).
BOOTSTRAP_REPS = 2000

Groups = Sequence[Sequence[float] | np.ndarray]
"""Per-task score arrays of one method: one array of per-seed scores per task."""


def _arrays(groups: Groups, what: str) -> list[np.ndarray]:
    arrays = [np.asarray(g, dtype=np.float64).reshape(-1) for g in groups]
    if not arrays or any(a.size == 0 for a in arrays):
        raise ValueError(f"{what}: needs at least one task, and at least one run in each")
    if not all(np.isfinite(a).all() for a in arrays):
        raise ValueError(f"{what}: scores hold NaN or inf")
    return arrays


def iqm(scores: Sequence[float] | np.ndarray) -> float:
    """Interquartile mean: the mean of the middle 50% of the scores (25% cut at each end)."""
    from scipy.stats import trim_mean

    x = np.asarray(scores, dtype=np.float64).reshape(-1)
    if x.size == 0:
        raise ValueError("iqm needs at least one score")
    return float(trim_mean(x, 0.25))


def probability_of_improvement(
    x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray
) -> float:
    """``P(X > Y) + P(X = Y) / 2`` over all pairs of a run of ``x`` and a run of ``y``."""
    a, b = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (x, y))
    if a.size == 0 or b.size == 0:
        raise ValueError("probability_of_improvement needs at least one score in each sample")
    wins = (a[:, None] > b[None, :]).mean()
    ties = (a[:, None] == b[None, :]).mean()
    return float(wins + ties / 2)


def _check_seeds(groups: Sequence[np.ndarray], allow_few_seeds: bool) -> None:
    fewest = min(a.size for a in groups)
    if fewest < MIN_BOOTSTRAP_SEEDS and not allow_few_seeds:
        raise ValueError(
            f"a group has only {fewest} run(s): bootstrap intervals need at least "
            f"{MIN_BOOTSTRAP_SEEDS} per method and task (with 3 they are about 3 times too "
            "narrow); use Welch's interval, or compute them anyway (terl compare "
            "--allow-few-seeds, allow_few_seeds=True)"
        )


def stratified_bootstrap_ci(
    strata: Sequence[Groups],
    statistic: Callable[..., float],
    *,
    confidence: float = CONFIDENCE,
    reps: int = BOOTSTRAP_REPS,
    seed: int = 0,
    allow_few_seeds: bool = False,
) -> tuple[float, float, float]:
    """A statistic of one or more methods' scores and its percentile bootstrap interval.

    Args:
        strata: One entry per method, each a sequence of per-task score arrays. Every
            (method, task) array is resampled with replacement on its own.
        statistic: Called as ``statistic(method_0_groups, method_1_groups, ...)``, each a list
            of per-task arrays, returning a float.
        confidence: Two-sided level of the interval.
        reps: Bootstrap resamples.
        seed: Seeds the resampling (the interval is reproducible).
        allow_few_seeds: Compute even when a group has fewer than :data:`MIN_BOOTSTRAP_SEEDS`.

    Returns:
        ``(estimate, low, high)``: the statistic on the data, and the interval's ends.

    Raises:
        ValueError: For an empty or non-finite group, too few runs, a bad level or ``reps``.
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 100:
        raise ValueError(f"reps must be an int >= 100, got {reps!r}")
    methods = [_arrays(groups, f"method {i}") for i, groups in enumerate(strata)]
    _check_seeds([a for groups in methods for a in groups], allow_few_seeds)
    rng = np.random.default_rng(seed)
    estimate = float(statistic(*methods))
    samples = np.empty(reps)
    for rep in range(reps):
        resampled = [[a[rng.integers(0, a.size, a.size)] for a in groups] for groups in methods]
        samples[rep] = statistic(*resampled)
    tail = (1 - confidence) / 2 * 100
    low, high = np.percentile(samples, [tail, 100 - tail])
    return estimate, float(low), float(high)


def iqm_ci(groups: Groups, **kwargs) -> tuple[float, float, float]:
    """IQM of one method's runs pooled over tasks, with its stratified bootstrap interval.

    Example:
        >>> scores = [np.arange(10.0), np.arange(10.0) + 5]  # two tasks, 10 seeds each
        >>> estimate, low, high = iqm_ci(scores)
        >>> estimate, low < estimate < high
        (7.0, True)
    """
    return stratified_bootstrap_ci([groups], lambda g: iqm(np.concatenate(g)), **kwargs)


def probability_of_improvement_ci(
    method: Groups, baseline: Groups, **kwargs
) -> tuple[float, float, float]:
    """Mean over tasks of ``P(method's run > baseline's run)``, with its bootstrap interval.

    Raises:
        ValueError: If the two have different numbers of tasks (besides the bootstrap's).
    """
    if len(method) != len(baseline):
        raise ValueError(f"{len(method)} tasks for the method but {len(baseline)} for the baseline")

    def statistic(x: list[np.ndarray], y: list[np.ndarray]) -> float:
        return float(np.mean([probability_of_improvement(a, b) for a, b in zip(x, y, strict=True)]))

    return stratified_bootstrap_ci([method, baseline], statistic, **kwargs)


def t_interval_width_ratio(seeds: int, reps: int = 4000, seed: int = 0) -> float:
    """How much narrower the bootstrap's 90% interval of a mean is than Student's t, on average.

    For normal samples of ``seeds`` values: the mean over draws of (bootstrap width / t width).
    The measured reason for :data:`MIN_BOOTSTRAP_SEEDS`.
    """
    from terl_wrappers.analysis.stats import mean_ci

    rng = np.random.default_rng(seed)
    ratios = []
    for _ in range(200):
        x = rng.normal(size=seeds)
        _, low, high = stratified_bootstrap_ci(
            [[x]],
            lambda g: float(g[0].mean()),
            reps=reps // 4,
            seed=int(rng.integers(1 << 31)),
            allow_few_seeds=True,
        )
        ratios.append((high - low) / (2 * mean_ci(x)[1]))
    return float(np.mean([r for r in ratios if math.isfinite(r)]))
