"""Two methods side by side: per-run metrics, their difference and a 90% CI, and a verdict.

The paper's tables give each method's mean; a claim such as "TERL loses less under action
noise than SAC" is about a difference. Here every run (seed) is one sample of a metric:

* ``return``: mean unperturbed return of the run's robustness episodes;
* ``kept_mass``, ``kept_action_noise``, ``kept_obs_noise``: the run's mean perturbed return at
  each level as a percentage of its own unperturbed mean, averaged over the levels;
* ``compressed_bytes``: mean compressed size of the run's rolled-out trajectories;
* ``shared_bits``: bits per step of its held-out actions under the task's shared predictor.

:func:`compare` gives ``mean(method) - mean(baseline)`` over seeds with Welch's interval
(:func:`~terl_wrappers.analysis.stats.difference_ci`), and its verdict: ``better`` or
``worse`` when the whole interval lies on one side of zero, else ``cannot be told``.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from terl_wrappers.analysis.compression import CompressionResult
from terl_wrappers.analysis.robustness import BASELINE, PAPER_GRIDS, EpisodeResult, run_means
from terl_wrappers.analysis.runs import task_label
from terl_wrappers.analysis.stats import CONFIDENCE, difference_ci, mean_ci

if TYPE_CHECKING:  # predictability imports torch
    from terl_wrappers.analysis.predictability import RunBits


@dataclass(frozen=True)
class Metric:
    """A per-run metric: how it reads and which way is better."""

    label: str
    higher_is_better: bool


METRICS: dict[str, Metric] = {
    "return": Metric("return (unperturbed)", True),
    "kept_mass": Metric("performance kept under mass change (%)", True),
    "kept_action_noise": Metric("performance kept under action noise (%)", True),
    "kept_obs_noise": Metric("performance kept under observation noise (%)", True),
    "compressed_bytes": Metric("compressed bytes per trajectory", False),
    "shared_bits": Metric("bits per step, shared predictor", False),
}
"""Metric name -> what it is; the names of :func:`run_metrics`'s values."""


@dataclass(frozen=True)
class RunMetrics:
    """One run's metrics.

    Attributes:
        run: The run's name.
        task: Short task name.
        method: The method.
        seed: The training seed (``None`` if unknown).
        values: Metric name (of :data:`METRICS`) -> value, for the metrics its results hold.
    """

    run: str
    task: str
    method: str
    seed: int | None
    values: dict[str, float]


def run_metrics(
    robustness: Sequence[EpisodeResult],
    compression: Sequence[CompressionResult] = (),
    predictability: Sequence[RunBits] = (),
) -> list[RunMetrics]:
    """Every run's metrics from the report's robustness, compression and predictability rows.

    A run's performance kept is left out where its unperturbed mean return is not positive
    (a percentage of it would mean nothing).
    """
    identity: dict[str, tuple[str, str, int | None]] = {}
    values: dict[str, dict[str, float]] = defaultdict(dict)
    for r in (*robustness, *compression, *predictability):
        identity.setdefault(r.run, (r.task, r.method, r.seed))
    means = run_means(robustness)
    base = {run: v for (_, _, run, pert, _), v in means.items() if pert == BASELINE}
    levels: dict[tuple[str, str], list[float]] = defaultdict(list)
    for (_, _, run, pert, _), value in means.items():
        if pert != BASELINE:
            levels[(run, pert)].append(value)
    for run, value in base.items():
        values[run]["return"] = value
    for (run, pert), perturbed in levels.items():
        if pert in PAPER_GRIDS and base.get(run, 0.0) > 0:
            values[run][f"kept_{pert}"] = 100.0 * float(np.mean(perturbed)) / base[run]
    sizes: dict[str, list[int]] = defaultdict(list)
    for c in compression:
        sizes[c.run].append(c.compressed_bytes)
    for run, episode_sizes in sizes.items():
        values[run]["compressed_bytes"] = float(np.mean(episode_sizes))
    for bits in predictability:
        if math.isfinite(bits.shared_bits):
            values[bits.run]["shared_bits"] = bits.shared_bits
    return [RunMetrics(run, *identity[run], values=dict(values[run])) for run in identity]


@dataclass(frozen=True)
class Comparison:
    """``method`` against ``baseline`` on one task and metric."""

    task: str
    metric: str
    method: str
    baseline: str
    method_values: tuple[float, ...]
    baseline_values: tuple[float, ...]
    difference: float
    half_width: float
    confidence: float

    @property
    def interval(self) -> tuple[float, float]:
        """The difference's confidence interval (NaN bounds with fewer than 2 seeds a side)."""
        return self.difference - self.half_width, self.difference + self.half_width

    @property
    def verdict(self) -> str:
        """``better``/``worse`` (the whole interval on one side of 0), else ``cannot be told``."""
        if not math.isfinite(self.half_width):
            return "cannot be told (fewer than 2 seeds)"
        low, high = self.interval
        if low > 0 or high < 0:
            higher = low > 0
            return "better" if higher == METRICS[self.metric].higher_is_better else "worse"
        return "cannot be told"


def compare(
    runs: Iterable[RunMetrics],
    method: str,
    baseline: str,
    metric: str,
    *,
    task: str | None = None,
    confidence: float = CONFIDENCE,
) -> Comparison:
    """``method`` minus ``baseline`` on ``metric``, over their runs on ``task``.

    Args:
        runs: Per-run metrics (:func:`run_metrics`).
        method: The method compared.
        baseline: The method it is compared with.
        metric: A name of :data:`METRICS`.
        task: The task (default: the only task of the runs).
        confidence: The interval's level.

    Raises:
        ValueError: If the metric is unknown, the task ambiguous, or a method has no run with
            the metric.

    Example:
        >>> runs = [RunMetrics(f"r{i}", "walker-walk", m, i, {"return": v})
        ...         for i, (m, v) in enumerate([("a", 9.0), ("a", 11.0), ("b", 4.0), ("b", 6.0)])]
        >>> c = compare(runs, "a", "b", "return")
        >>> c.difference, c.verdict
        (5.0, 'better')
    """
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; known: {', '.join(METRICS)}")
    runs = list(runs)
    tasks = sorted({r.task for r in runs})
    if task is None:
        if len(tasks) != 1:
            raise ValueError(
                f"the runs are on {len(tasks)} tasks ({', '.join(tasks)}): choose one with "
                "task= (terl compare --task)"
            )
        task = tasks[0]
    samples = []
    for name in (method, baseline):
        values = tuple(
            r.values[metric]
            for r in runs
            if r.task == task and r.method == name and metric in r.values
        )
        if not values:
            raise ValueError(f"no run of {name!r} on {task!r} has the metric {metric!r}")
        samples.append(values)
    difference, half = difference_ci(samples[0], samples[1], confidence)
    return Comparison(task, metric, method, baseline, *samples, difference, half, confidence)


def _number(value: float) -> str:
    return f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"


def interval_text(mean: float, half: float) -> str:
    """``mean ± half`` to 3 significant digits (whole numbers from 100 on)."""
    if not math.isfinite(half):
        return f"{_number(mean)} (one seed)"
    return f"{_number(mean)} ± {_number(half)}"


def comparison_table(comparisons: Sequence[Comparison]) -> str:
    """The comparisons as Markdown: both means, the difference with its CI, the verdict."""
    rows = [
        "| task | metric | method | baseline | method's mean | baseline's mean | difference "
        "[CI] | verdict |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in comparisons:
        own, other = (mean_ci(v, c.confidence) for v in (c.method_values, c.baseline_values))
        low, high = c.interval
        interval = (
            f"{_number(c.difference)} [{_number(low)}, {_number(high)}]"
            if math.isfinite(c.half_width)
            else f"{_number(c.difference)} (one seed)"
        )
        rows.append(
            f"| {task_label(c.task)} | {METRICS[c.metric].label} | `{c.method}` | `{c.baseline}` | "
            f"{interval_text(*own)} (n={len(c.method_values)}) | "
            f"{interval_text(*other)} (n={len(c.baseline_values)}) | {interval} | {c.verdict} |"
        )
    return "\n".join(rows) + "\n"
