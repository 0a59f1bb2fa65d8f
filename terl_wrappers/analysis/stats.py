"""Means and confidence intervals as the paper reports them (90%, over seeds).

Intervals use Student's t distribution (``n - 1`` degrees of freedom): with the few seeds of a
typical run set, the normal quantile would understate the uncertainty.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: The paper's confidence level.
CONFIDENCE = 0.9


def t_quantile(confidence: float, dof: float) -> float:
    """The two-sided ``confidence`` quantile of Student's t with ``dof`` degrees of freedom."""
    from scipy.special import stdtrit  # lazily: scipy is slow to import

    return float(stdtrit(dof, 0.5 + confidence / 2))


def _validate_confidence(confidence: float) -> float:
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    return float(confidence)


def mean_ci(
    values: Sequence[float] | np.ndarray, confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """Mean and half-width of its ``confidence`` interval (Student t, ``n - 1`` dof).

    The half-width is NaN for fewer than two values (no spread to estimate).

    Raises:
        ValueError: If ``values`` is empty or ``confidence`` not in (0, 1).

    Example:
        >>> mean, half = mean_ci([1.0, 2.0, 3.0])
        >>> round(mean, 3), round(half, 3)  # t(0.95, 2 dof) = 2.920, sem = 0.577
        (2.0, 1.686)
    """
    confidence = _validate_confidence(confidence)
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    if x.size == 0:
        raise ValueError("mean_ci needs at least one value")
    mean = float(x.mean())
    if x.size < 2:
        return mean, math.nan
    sem = float(x.std(ddof=1)) / math.sqrt(x.size)
    return mean, t_quantile(confidence, x.size - 1) * sem


def difference_ci(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    confidence: float = CONFIDENCE,
) -> tuple[float, float]:
    """``mean(a) - mean(b)`` and the half-width of its ``confidence`` interval (Welch's t).

    For comparing two methods over their seeds: the samples are independent and their variances
    need not be equal, so the t quantile uses the Welch-Satterthwaite degrees of freedom. The
    half-width is NaN if either sample has fewer than two values, and 0 if neither varies.

    Raises:
        ValueError: If a sample is empty or ``confidence`` not in (0, 1).

    Example:
        >>> diff, half = difference_ci([3.0, 4.0, 5.0], [1.0, 2.0, 3.0])
        >>> diff, round(half, 3)  # sem sqrt(1/3 + 1/3), 4 dof: t(0.95, 4) = 2.132
        (2.0, 1.741)
    """
    confidence = _validate_confidence(confidence)
    x, y = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (a, b))
    if x.size == 0 or y.size == 0:
        raise ValueError("difference_ci needs at least one value in each sample")
    diff = float(x.mean() - y.mean())
    if x.size < 2 or y.size < 2:
        return diff, math.nan
    va, vb = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    if va + vb == 0.0:
        return diff, 0.0
    dof = (va + vb) ** 2 / (va**2 / (x.size - 1) + vb**2 / (y.size - 1))
    return diff, t_quantile(confidence, dof) * math.sqrt(va + vb)


def average_ci(
    groups: Sequence[Sequence[float] | np.ndarray], confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """Mean over groups of each group's mean, and the half-width of its confidence interval.

    For the paper's aggregates over tasks: each group holds one task's per-seed values, the
    estimate is the average of the task means (every task weighs the same, whatever its number
    of seeds), and its standard error ``sqrt(sum_g s_g^2 / n_g) / G`` combines the tasks'
    independent errors (the spread *between* tasks is not noise). The t quantile uses the
    Welch-Satterthwaite degrees of freedom. The half-width is NaN if a group has fewer than two
    values.

    Raises:
        ValueError: If there is no group, or a group is empty.

    Example:
        >>> mean, half = average_ci([[1.0, 1.0], [3.0, 3.0]])
        >>> mean, half
        (2.0, 0.0)
    """
    confidence = _validate_confidence(confidence)
    arrays = [np.asarray(g, dtype=np.float64).reshape(-1) for g in groups]
    if not arrays or any(a.size == 0 for a in arrays):
        raise ValueError("average_ci needs at least one group, and no empty group")
    mean = float(np.mean([a.mean() for a in arrays]))
    if any(a.size < 2 for a in arrays):
        return mean, math.nan
    variances = np.array([a.var(ddof=1) / a.size for a in arrays])  # squared sem per group
    sem = math.sqrt(variances.sum()) / len(arrays)
    if sem == 0.0:
        return mean, 0.0
    dof_terms = np.array([v**2 / (a.size - 1) for v, a in zip(variances, arrays, strict=True)])
    dof = variances.sum() ** 2 / dof_terms.sum()
    return mean, t_quantile(confidence, dof) * sem


def welch_p_greater(
    a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, margin: float = 0.0
) -> float:
    """One-sided p-value of Welch's test of ``mean(a) - mean(b) <= margin``.

    Small when the data say that ``a``'s mean exceeds ``b``'s by more than ``margin``. NaN if
    either sample has fewer than two values; 0 or 1 if neither varies.

    Raises:
        ValueError: If a sample is empty or ``margin`` is not finite.

    Example:
        >>> round(welch_p_greater([3.0, 4.0, 5.0], [1.0, 2.0, 3.0]), 4)  # t = 2.449, 4 dof
        0.0353
    """
    from scipy.special import stdtr

    if not math.isfinite(margin):
        raise ValueError(f"margin must be finite, got {margin}")
    x, y = (np.asarray(v, dtype=np.float64).reshape(-1) for v in (a, b))
    if x.size == 0 or y.size == 0:
        raise ValueError("welch_p_greater needs at least one value in each sample")
    if x.size < 2 or y.size < 2:
        return math.nan
    excess = float(x.mean() - y.mean()) - margin
    va, vb = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    if va + vb == 0.0:
        return 0.0 if excess > 0 else 1.0
    dof = (va + vb) ** 2 / (va**2 / (x.size - 1) + vb**2 / (y.size - 1))
    return float(1.0 - stdtr(dof, excess / math.sqrt(va + vb)))


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error), in the order given.

    NaN p-values stay NaN and are not counted in the family.

    Example:
        >>> holm([0.01, 0.04, 0.03])  # 0.01 * 3, then max(0.03 * 2, 0.03), then 0.04 * 1
        [0.03, 0.06, 0.06]
    """
    order = sorted((p, i) for i, p in enumerate(p_values) if not math.isnan(p))
    adjusted = [math.nan] * len(p_values)
    running = 0.0
    for rank, (p, i) in enumerate(order):
        running = max(running, min(1.0, (len(order) - rank) * p))
        adjusted[i] = running
    return adjusted
