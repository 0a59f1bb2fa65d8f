"""Two methods side by side: per-run metrics, their difference and a 90% CI, and a verdict.

The paper's tables give each method's mean; a claim such as "TERL loses less under action
noise than SAC" is about a difference. Here every run (seed) is one sample of a metric:

* ``return``: mean unperturbed return of the run's robustness episodes;
* ``kept_mass``, ``kept_action_noise``, ``kept_obs_noise`` (and ``kept_<name>`` of every other
  perturbation ``terl evaluate`` knows, e.g. ``kept_push``): the run's mean perturbed return at
  each level as a percentage of its own unperturbed mean, averaged over the levels;
* ``compressed_bytes``: mean compressed size of the run's rolled-out trajectories;
* ``shared_bits``: bits per step of its held-out actions under the task's shared predictor.

:func:`compare` gives ``mean(method) - mean(baseline)`` over seeds with Welch's interval
(:func:`~terl_wrappers.analysis.stats.difference_ci`), and its verdict: ``better`` or
``worse`` when the whole interval lies on one side of zero, else ``cannot be told``.

The runs compared must have been evaluated alike: a run missing levels (an interrupted
``terl evaluate``) or evaluated with other levels or episode counts (two ``terl evaluate``
calls) would average over other things than the rest, and move a verdict unseen.
:func:`compare` refuses such runs (:func:`check_evaluations` names them and what differs);
:func:`restrict_to_common` keeps the levels and episodes that all of them share.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from terl_wrappers.analysis.compression import CompressionResult
from terl_wrappers.analysis.perturbations import PAPER_GRIDS, PERTURBATIONS
from terl_wrappers.analysis.robustness_aggregation import block_of, evaluated_blocks, run_means
from terl_wrappers.analysis.robustness_store import BASELINE, BASELINE_LEVEL, EpisodeResult
from terl_wrappers.analysis.runs import task_label
from terl_wrappers.analysis.stats import CONFIDENCE, difference_ci, mean_ci

if TYPE_CHECKING:  # predictability imports torch
    from terl_wrappers.analysis.predictability import RunBits


@dataclass(frozen=True)
class Metric:
    """A per-run metric: how it reads and which way is better."""

    label: str
    higher_is_better: bool


#: Perturbations whose performance kept is a metric: the paper's three first, then the others.
_KEPT = (*PAPER_GRIDS, *(name for name in PERTURBATIONS if name not in PAPER_GRIDS))
METRICS: dict[str, Metric] = {
    "return": Metric("return (unperturbed)", True),
    **{
        f"kept_{name}": Metric(f"performance kept under {PERTURBATIONS[name].section} (%)", True)
        for name in _KEPT
    },
    "compressed_bytes": Metric("compressed bytes per trajectory", False),
    "shared_bits": Metric("bits per step, shared predictor", False),
}
"""Metric name -> what it is; the names of :func:`run_metrics`'s values."""
#: The robustness blocks each metric is a mean over (metrics of other inputs: none).
PERTURBATIONS_OF: dict[str, tuple[str, ...]] = {
    "return": (BASELINE,),
    **{f"kept_{pert}": (BASELINE, pert) for pert in _KEPT},
}

Block = tuple[str, float]
"""``(perturbation, level)`` of robustness rows; ``("none", 0.0)`` for the unperturbed ones."""


@dataclass(frozen=True)
class RunMetrics:
    """One run's metrics.

    Attributes:
        run: The run's name.
        task: Short task name.
        method: The method.
        seed: The training seed (``None`` if unknown).
        values: Metric name (of :data:`METRICS`) -> value, for the metrics its results hold.
        blocks: ``(perturbation, level)`` -> the episode numbers of its robustness rows: what
            ``return`` and ``kept_*`` are means over (empty without robustness rows).
        missing: Metric name -> why the run lacks it although its inputs hold its data (an
            unperturbed mean return that is not positive, bits that are not finite).
    """

    run: str
    task: str
    method: str
    seed: int | None
    values: dict[str, float]
    blocks: Mapping[Block, frozenset[int]] = field(default_factory=dict)
    missing: Mapping[str, str] = field(default_factory=dict)


def run_metrics(
    robustness: Sequence[EpisodeResult],
    compression: Sequence[CompressionResult] = (),
    predictability: Sequence[RunBits] = (),
) -> list[RunMetrics]:
    """Every run's metrics from the report's robustness, compression and predictability rows.

    A run's performance kept is left out where its unperturbed mean return is not positive
    (a percentage of it would mean nothing), and its bits where they are not finite; its
    :attr:`RunMetrics.missing` says so. Each run's levels and episodes are kept in
    :attr:`RunMetrics.blocks`, for :func:`compare` to check that runs were evaluated alike.
    """
    identity: dict[str, tuple[str, str, int | None]] = {}
    values: dict[str, dict[str, float]] = defaultdict(dict)
    missing: dict[str, dict[str, str]] = defaultdict(dict)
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
        if pert not in PERTURBATIONS:
            continue
        if run not in base:
            missing[run][f"kept_{pert}"] = "it has no unperturbed episodes to keep a share of"
        elif base[run] <= 0:
            missing[run][f"kept_{pert}"] = (
                f"its unperturbed mean return ({base[run]:.4g}) is not positive"
            )
        else:
            values[run][f"kept_{pert}"] = 100.0 * float(np.mean(perturbed)) / base[run]
    sizes: dict[str, list[int]] = defaultdict(list)
    for c in compression:
        sizes[c.run].append(c.compressed_bytes)
    for run, episode_sizes in sizes.items():
        values[run]["compressed_bytes"] = float(np.mean(episode_sizes))
    for bits in predictability:
        if math.isfinite(bits.shared_bits):
            values[bits.run]["shared_bits"] = bits.shared_bits
        else:
            missing[bits.run]["shared_bits"] = (
                f"its shared_bits in the predictability results is {bits.shared_bits} (not "
                "finite; terl predictability now leaves such a run out and says why)"
            )
    blocks = evaluated_blocks(robustness)
    return [
        RunMetrics(
            run,
            *identity[run],
            values=dict(values[run]),
            blocks=blocks.get(run, {}),
            missing=dict(missing[run]),
        )
        for run in identity
    ]


def _one_task(runs: Sequence[RunMetrics], task: str | None) -> str:
    if task is not None:
        return task
    tasks = sorted({r.task for r in runs})
    if len(tasks) != 1:
        raise ValueError(
            f"the runs are on {len(tasks)} tasks ({', '.join(tasks)}): choose one with "
            "task= (terl compare --task)"
        )
    return tasks[0]


def _level_text(level: float) -> str:
    return f"{level:g}"


def blocks_text(blocks: Iterable[Block]) -> str:
    """Blocks in words, grouped by perturbation.

    Example:
        >>> blocks_text([("mass", 0.75), ("none", 0.0), ("mass", 0.5), ("obs_noise", 0.1)])
        'unperturbed; mass 0.5, 0.75; obs_noise 0.1'
    """
    by_pert: dict[str, list[float]] = defaultdict(list)
    for pert, level in blocks:
        by_pert[pert].append(level)
    order = [BASELINE, *PAPER_GRIDS, *sorted(set(by_pert) - {BASELINE, *PAPER_GRIDS})]
    parts = []
    for pert in (p for p in order if p in by_pert):
        if pert == BASELINE:
            parts.append("unperturbed")
        else:
            parts.append(f"{pert} {', '.join(map(_level_text, sorted(set(by_pert[pert]))))}")
    return "; ".join(parts)


def episodes_text(episodes: Iterable[int]) -> str:
    """Episode numbers in words: ``"0-29"`` for a range, else the numbers.

    Example:
        >>> episodes_text(range(30)), episodes_text([0, 1, 5])
        ('0-29', '0, 1, 5')
    """
    numbers = sorted(set(episodes))
    if not numbers:
        return "none"
    if numbers == list(range(numbers[0], numbers[-1] + 1)) and len(numbers) > 2:
        return f"{numbers[0]}-{numbers[-1]}"
    return ", ".join(map(str, numbers))


def _count_text(episodes: frozenset[int]) -> str:
    """``"30"`` for episodes 0-29, else the count and the numbers."""
    if episodes == frozenset(range(len(episodes))):
        return str(len(episodes))
    return f"{len(episodes)} ({episodes_text(episodes)})"


def _scoped(runs: Iterable[RunMetrics], method: str, baseline: str, task: str) -> list[RunMetrics]:
    return [r for r in runs if r.task == task and r.method in (method, baseline) and r.blocks]


def check_evaluations(
    runs: Iterable[RunMetrics],
    method: str,
    baseline: str,
    metrics: Iterable[str],
    *,
    task: str | None = None,
) -> None:
    """Refuse runs of ``method`` and ``baseline`` that were not evaluated alike for ``metrics``.

    Every run with robustness rows must have the same levels of the perturbations the metrics
    are means over (:data:`PERTURBATIONS_OF`), each with the same episodes.

    Raises:
        ValueError: Naming the runs that lack levels (and which), or whose episodes per level
            differ (and how), and saying what to do.
    """
    runs = list(runs)
    task = _one_task(runs, task)
    metrics = list(metrics)
    perts = {p for m in metrics for p in PERTURBATIONS_OF.get(m, ())}
    scoped = _scoped(runs, method, baseline, task)
    if not perts or not scoped:
        return
    held = {r.run: {b: e for b, e in r.blocks.items() if b[0] in perts} for r in scoped}
    every = set().union(*held.values())
    problems = []
    lacking: dict[frozenset[Block], list[str]] = defaultdict(list)
    for r in scoped:
        lacks = frozenset(every - held[r.run].keys())
        if lacks:
            lacking[lacks].append(r.run)
    for lacks, names in lacking.items():
        problems.append(f"{', '.join(names)} lack{'s' * (len(names) == 1)} {blocks_text(lacks)}")
    if len({e for blocks in held.values() for e in blocks.values()}) > 1:
        by_episodes: dict[str, list[str]] = defaultdict(list)
        for r in scoped:
            kinds = sorted(set(held[r.run].values()), key=lambda e: (len(e), sorted(e)))
            by_episodes[" or ".join(map(_count_text, kinds))].append(r.run)
        problems.append(
            "they differ in episodes per level: "
            + "; ".join(f"{text} in {', '.join(names)}" for text, names in by_episodes.items())
        )
    if problems:
        labels = ", ".join(METRICS[m].label for m in metrics if m in PERTURBATIONS_OF)
        raise ValueError(
            f"the runs of {method!r} and {baseline!r} on {task} were not evaluated alike, so "
            f"their means ({labels}) would not compare:\n  "
            + "\n  ".join(problems)
            + "\nEvaluate what is missing (terl evaluate with the same levels, --episodes and "
            "-o resumes the CSV and runs only the missing blocks), or compare on the levels and "
            "episodes that every run has (terl compare --common-levels; restrict_to_common)"
        )


def restrict_to_common(
    results: Sequence[EpisodeResult],
    method: str,
    baseline: str,
    *,
    task: str | None = None,
) -> tuple[list[EpisodeResult], str]:
    """The robustness rows cut down to the levels and episodes every compared run has.

    On each task (or on ``task``), the runs of ``method`` and ``baseline`` keep the blocks
    that all of them have, and of those the episode numbers that every such block has; the
    rows of other methods and tasks are kept as they are.

    Returns:
        The rows, and a sentence per task saying what the comparison is on and what was left
        out.

    Raises:
        ValueError: If the runs share no unperturbed episodes (nothing to compare), or there
            are no rows of both methods on the task.
    """
    scoped = [
        r for r in results if r.method in (method, baseline) and (task is None or r.task == task)
    ]
    tasks = sorted({r.task for r in scoped})
    if not tasks:
        where = "" if task is None else f" on {task}"
        raise ValueError(f"the robustness rows hold no run of {method!r} or {baseline!r}{where}")
    keep: dict[str, tuple[set[Block], frozenset[int]]] = {}
    notes = []
    for name in tasks:
        of_task = [r for r in scoped if r.task == name]
        blocks = evaluated_blocks(of_task)
        every = set().union(*(b.keys() for b in blocks.values()))
        shared = set.intersection(*(set(b) for b in blocks.values()))
        episode_sets = [b[k] for b in blocks.values() for k in shared]
        episodes = frozenset.intersection(*episode_sets) if episode_sets else frozenset()
        if (BASELINE, BASELINE_LEVEL) not in shared or not episodes:
            raise ValueError(
                f"the {len(blocks)} runs of {method!r} and {baseline!r} on {name} share no "
                f"unperturbed episodes (levels all of them have: {blocks_text(shared) or 'none'}"
                f"; episodes: {episodes_text(episodes)}), so there is nothing to compare: "
                "evaluate them alike (terl evaluate)"
            )
        all_episodes = {e for b in blocks.values() for v in b.values() for e in v}
        left_out = []
        if every - shared:
            left_out.append(blocks_text(every - shared))
        if all_episodes - episodes:
            left_out.append(f"episodes {episodes_text(all_episodes - episodes)}")
        notes.append(
            f"Compared on the levels and episodes all {len(blocks)} runs of {method!r} and "
            f"{baseline!r} on {name} have: {blocks_text(shared)} (episodes "
            f"{episodes_text(episodes)} of each). "
            + (f"Left out: {'; '.join(left_out)}." if left_out else "Nothing was left out.")
        )
        for r in of_task:
            keep.setdefault(r.run, (shared, episodes))
    kept = [
        r
        for r in results
        if r.run not in keep or (block_of(r) in keep[r.run][0] and r.episode in keep[r.run][1])
    ]
    return kept, "\n".join(notes)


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
        ValueError: If the metric is unknown, the task ambiguous, a method has no run with
            the metric, or the runs were not evaluated alike (:func:`check_evaluations`).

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
    task = _one_task(runs, task)
    check_evaluations(runs, method, baseline, [metric], task=task)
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


def bootstrap_table(
    comparisons: Sequence[Comparison], *, allow_few_seeds: bool = False, seed: int = 0
) -> str:
    """rliable's measures for the same comparisons, as Markdown: IQM and P(improvement).

    Per comparison: each method's interquartile mean over its runs and the probability that a
    run of ``method`` does better than a run of ``baseline`` (in the metric's better
    direction), each with a percentile interval of a bootstrap stratified by method
    (:mod:`~terl_wrappers.analysis.bootstrap`).

    Raises:
        ValueError: If a method has fewer than
            :data:`~terl_wrappers.analysis.bootstrap.MIN_BOOTSTRAP_SEEDS` runs and
            ``allow_few_seeds`` is not set.
    """
    from terl_wrappers.analysis.bootstrap import iqm_ci, probability_of_improvement_ci

    rows = [
        "| task | metric | method | baseline | method's IQM [CI] | baseline's IQM [CI] | "
        "P(method better) [CI] |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in comparisons:
        options = {"confidence": c.confidence, "seed": seed, "allow_few_seeds": allow_few_seeds}
        own = iqm_ci([c.method_values], **options)
        other = iqm_ci([c.baseline_values], **options)
        # The probability of improvement is about doing better: flip the sign where lower is.
        sign = 1.0 if METRICS[c.metric].higher_is_better else -1.0
        better = probability_of_improvement_ci(
            [np.multiply(sign, c.method_values)], [np.multiply(sign, c.baseline_values)], **options
        )
        cells = [f"{_number(e)} [{_number(lo)}, {_number(hi)}]" for e, lo, hi in (own, other)]
        rows.append(
            f"| {task_label(c.task)} | {METRICS[c.metric].label} | `{c.method}` | `{c.baseline}` | "
            f"{cells[0]} (n={len(c.method_values)}) | {cells[1]} (n={len(c.baseline_values)}) | "
            f"{better[0]:.2f} [{better[1]:.2f}, {better[2]:.2f}] |"
        )
    return "\n".join(rows) + "\n"
