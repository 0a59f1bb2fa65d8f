"""Tables as Markdown: scores, performance kept under perturbations, compressibility, smoothness.

* Scores: mean over seeds ± the half-width of the 90% confidence interval of the mean (Student t,
  ``n - 1`` degrees of freedom), one row per task, one column per method; the best mean of each
  task in bold. The score of a run is its final evaluation return (``summary.json``'s
  ``eval_return_mean``), or its mean unperturbed return in a robustness CSV.
* Performance kept: ``100 * perturbed / unperturbed`` mean return per method and level, averaged
  over tasks (:func:`~terl_wrappers.analysis.robustness_aggregation.performance_kept`); the best
  method of each level in bold.
* Compressibility: normalized compressed size per task and on average (lower is better, so the
  smallest is bold).
* Smoothness: each measure of :mod:`~terl_wrappers.analysis.smoothness` per task and method, mean
  over runs ± the 90% confidence interval.
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from terl_wrappers.analysis.compression import (
    CompressionResult,
    normalized_sizes,
    read_compression,
    summarize_compression,
)
from terl_wrappers.analysis.perturbations import PERTURBATIONS
from terl_wrappers.analysis.robustness_aggregation import (
    performance_kept,
    perturbations_of,
    run_means,
)
from terl_wrappers.analysis.robustness_store import BASELINE, EpisodeResult, read_results
from terl_wrappers.analysis.runs import (
    SUMMARY_FILE,
    find_runs,
    method_label,
    order_methods,
    order_tasks,
    task_label,
)
from terl_wrappers.analysis.stats import CONFIDENCE, mean_ci

if TYPE_CHECKING:
    from terl_wrappers.analysis.smoothness import SmoothnessResult

#: Row titles of the performance-kept tables (the paper's three as in the paper) and the symbol
#: of the level.
KEPT_TITLES: dict[str, tuple[str, str]] = {
    **{name: (p.title, p.symbol) for name, p in PERTURBATIONS.items()},
    "mass": ("Mass scale", "s"),
    "action_noise": ("Action noise strength", "σ"),
    "obs_noise": ("Obs noise strength", "σ"),
}
#: Section titles of the performance-kept tables in :func:`write_tables`.
SECTION_TITLES: dict[str, str] = {name: p.section for name, p in PERTURBATIONS.items()}

Scores = Mapping[tuple[str, str], Sequence[float]]


def _digits(values: Sequence[float]) -> int:
    """Decimals for a table: none for returns in the hundreds, more for small numbers."""
    finite = [abs(v) for v in values if math.isfinite(v) and v != 0]
    if not finite:
        return 0
    scale = max(finite)
    return 0 if scale >= 100 else 1 if scale >= 10 else 2


def _cells(
    methods: Sequence[str],
    values: dict[str, float],
    pick_best: Callable[[Iterable[float]], float],
    render: Callable[[str], str],
) -> list[str]:
    """One table row's cells: ``render(method)``, the best value (if several) in bold, "–" if
    a method has no value."""
    best = pick_best(values.values()) if values else math.nan
    cells = []
    for method in methods:
        if method not in values:
            cells.append("–")
            continue
        cell = render(method)
        cells.append(f"**{cell}**" if values[method] == best and len(values) > 1 else cell)
    return cells


def _markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join([" --- "] * len(header)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def scores_from_runs(
    runs: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
) -> dict[tuple[str, str], list[float]]:
    """``{(task, method): [final evaluation return of each seed]}`` from runs' ``summary.json``.

    Raises:
        FileNotFoundError: If a path does not exist or holds no ``summary.json``.
    """
    scores: dict[tuple[str, str], list[float]] = defaultdict(list)
    for run in find_runs(runs, needs=SUMMARY_FILE):
        summary = json.loads((run.folder / SUMMARY_FILE).read_text())
        if "eval_return_mean" in summary:
            scores[(run.task, run.method)].append(float(summary["eval_return_mean"]))
    return dict(scores)


def scores_from_robustness(results: Sequence[EpisodeResult]) -> dict[tuple[str, str], list[float]]:
    """``{(task, method): [mean unperturbed return of each run]}`` from robustness rows."""
    scores: dict[tuple[str, str], list[float]] = defaultdict(list)
    for (task, method, _, pert, _), value in sorted(run_means(results).items()):
        if pert == BASELINE:
            scores[(task, method)].append(value)
    return dict(scores)


def scores_table(scores: Scores, confidence: float = CONFIDENCE) -> str:
    """Markdown: one row per task, one column per method, ``mean ± CI`` over seeds.

    Example:
        >>> scores = {("cheetah-run", "sac"): [800.0, 820.0]}
        >>> scores[("cheetah-run", "sac_terl")] = [850.0, 830.0]
        >>> print(scores_table(scores))
        | Task | TERL | SAC |
        | --- | --- | --- |
        | Cheetah Run | **840 ± 63** | 810 ± 63 |
        <BLANKLINE>
        Mean ± 90% CI of the mean over seeds (Student t, n−1 dof); n = 2 seeds per cell.
        <BLANKLINE>
    """
    if not scores:
        raise ValueError("no scores to tabulate")
    tasks = order_tasks(t for t, _ in scores)
    methods = order_methods(m for _, m in scores)
    rows = []
    for task in tasks:
        stats = {
            m: mean_ci(scores[(task, m)], confidence) for m in methods if scores.get((task, m))
        }
        digits = _digits([s[0] for s in stats.values()])

        def score(method: str, digits: int = digits, stats: dict = stats) -> str:
            mean, ci = stats[method]
            return f"{mean:.{digits}f}" + (f" ± {ci:.{digits}f}" if math.isfinite(ci) else "")

        means = {m: s[0] for m, s in stats.items()}
        rows.append([task_label(task), *_cells(methods, means, max, score)])
    counts = sorted({len(v) for v in scores.values() if len(v)})
    n = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}–{counts[-1]}"
    note = (
        f"Mean ± {confidence:.0%} CI of the mean over seeds (Student t, n−1 dof); "
        f"n = {n} seeds per cell."
    )
    return _markdown(["Task", *map(method_label, methods)], rows) + "\n" + note + "\n"


def performance_kept_table(
    results: Sequence[EpisodeResult], perturbation: str, *, pooled: bool = False
) -> str:
    """Markdown: one row per level of ``perturbation``, one column per method, in percent.

    ``perturbation`` is a name of :data:`~terl_wrappers.analysis.perturbations.PERTURBATIONS`,
    or any other name the results hold (a CSV of another tool).

    Raises:
        ValueError: If the name is unknown and not in the results, or the results hold no rows
            of that perturbation with an unperturbed baseline.
    """
    if perturbation not in PERTURBATIONS and all(r.perturbation != perturbation for r in results):
        raise ValueError(
            f"unknown perturbation {perturbation!r}; known: {', '.join(PERTURBATIONS)}"
        )
    table = performance_kept(results, pooled=pooled).get(perturbation, {})
    if not table:
        raise ValueError(f"no {perturbation!r} rows with an unperturbed baseline in the results")
    methods = order_methods(table)
    levels = sorted({level for per in table.values() for level in per})
    title, symbol = KEPT_TITLES.get(perturbation, (perturbation, "level"))
    entry = PERTURBATIONS.get(perturbation)
    rows = []
    for level in levels:
        values = {m: table[m][level] for m in methods if level in table[m]}
        cells = _cells(methods, values, max, lambda m, v=values: f"{v[m]:.1f}")
        shown = entry.format_level(level) if entry is not None else f"{level:.2f}"
        rows.append([f"{symbol}={shown}", *cells])
    return _markdown([title, *map(method_label, methods)], rows)


def compression_table(results: Sequence[CompressionResult], confidence: float = CONFIDENCE) -> str:
    """Markdown: normalized compressed size (mean ± CI) per task and averaged, plus raw bytes."""
    summary = summarize_compression(results, confidence)
    tasks = order_tasks(t for t in summary if t != "all")
    methods = order_methods({m for per in summary.values() for m in per})
    raw: dict[tuple[str, str], list[float]] = defaultdict(list)
    for size in normalized_sizes(results):
        raw[(size.task, size.method)].append(size.compressed_bytes)
    rows = []
    for task in [*tasks, "all"]:
        stats = summary[task]

        def size(method: str, task: str = task, stats: dict = stats) -> str:
            mean, ci = stats[method]
            cell = f"{mean:.2f}" + (f" ± {ci:.2f}" if math.isfinite(ci) else "")
            if task != "all":
                cell += f" ({np.mean(raw[(task, method)]):.0f} B)"
            return cell

        means = {m: s[0] for m, s in stats.items()}
        cells = _cells(methods, means, min, size)
        rows.append(["All tasks" if task == "all" else task_label(task), *cells])
    algorithm = results[0].algorithm
    note = (
        f"Compressed size ({algorithm}) of one episode's state-action trajectory rounded to "
        f"{results[0].decimals} decimal(s), divided per task by the largest method; mean ± "
        f"{confidence:.0%} CI over seeds (All tasks: over tasks and seeds); in brackets the mean "
        "size in bytes. Lower is more compressible."
    )
    return _markdown(["Task", *map(method_label, methods)], rows) + "\n" + note + "\n"


def smoothness_table(
    smoothness: str | os.PathLike[str] | Sequence[SmoothnessResult],
    confidence: float = CONFIDENCE,
) -> str:
    """Markdown: each smoothness measure per task and method, mean over runs ± CI, and a note.

    Args:
        smoothness: A smoothness CSV (``terl smoothness``), or its rows.
        confidence: Level of the intervals (Student t over runs).

    Raises:
        ValueError: If there are no rows.
    """
    from terl_wrappers.analysis.smoothness import read_smoothness, summarize_smoothness

    rows = read_smoothness(smoothness) if isinstance(smoothness, str | os.PathLike) else smoothness
    if not rows:
        raise ValueError(f"no smoothness rows to tabulate (in {smoothness})")
    note = (
        "Each run's final evaluation episodes, actions in [-1, 1]; a run's value is the mean "
        f"over its episodes, a cell the mean over runs ± {confidence:.0%} CI (Student t, n−1 "
        "dof). Lower is smoother for caps_smoothness, mean_abs_delta, mean_abs_jerk and "
        "high_frequency_share, simpler for the bytes per step; a higher periodicity_height is "
        "more periodic, periodicity_lag is its period in steps (0: none)."
    )
    return summarize_smoothness(rows, confidence) + "\n" + note + "\n"


def write_tables(
    output: str | os.PathLike[str] = "tables.md",
    *,
    robustness: str | os.PathLike[str] | None = None,
    runs: str | os.PathLike[str] | Sequence[str | os.PathLike[str]] | None = None,
    compression: str | os.PathLike[str] | None = None,
    pooled: bool = False,
    confidence: float = CONFIDENCE,
    smoothness: str | os.PathLike[str] | None = None,
) -> Path:
    """Write every table the inputs allow into one Markdown file.

    Args:
        output: The Markdown file.
        robustness: A robustness CSV: performance-kept tables, one per perturbation it holds
            (and scores, without ``runs``).
        runs: Run folders: scores from their final evaluations.
        compression: A compression CSV: the compressibility table.
        pooled: Performance kept as a ratio of returns pooled over tasks (default: the average
            over tasks of per-task ratios).
        confidence: Level of the intervals.
        smoothness: A smoothness CSV (``terl smoothness``): each measure per task and method,
            mean over runs ± CI (:func:`~terl_wrappers.analysis.smoothness.summarize_smoothness`).

    Raises:
        ValueError: If no input is given, or the smoothness CSV has no rows.
        FileNotFoundError: If an input does not exist.
    """
    if robustness is None and runs is None and compression is None and smoothness is None:
        raise ValueError("give at least one of robustness, runs, compression, smoothness")
    sections = ["# Results\n"]
    results = read_results(robustness) if robustness is not None else None
    if runs is not None:
        sections += [
            "## Scores (final evaluation return)\n",
            scores_table(scores_from_runs(runs), confidence),
        ]
    elif results is not None:
        scores = scores_from_robustness(results)
        if scores:
            sections += [
                "## Scores (unperturbed return, robustness evaluation)\n",
                scores_table(scores, confidence),
            ]
    if results is not None:
        kept = performance_kept(results, pooled=pooled)
        how = "pooled over tasks" if pooled else "averaged over tasks"
        for pert in (p for p in perturbations_of(results) if kept.get(p)):
            sections += [
                f"## Performance kept under {SECTION_TITLES.get(pert, pert)} (% of unperturbed, "
                f"{how})\n",
                performance_kept_table(results, pert, pooled=pooled),
            ]
    if compression is not None:
        sections += [
            "## Trajectory compressibility\n",
            compression_table(read_compression(compression), confidence),
        ]
    if smoothness is not None:
        sections += [
            "## Smoothness of the evaluation actions\n",
            smoothness_table(smoothness, confidence),
        ]
    path = Path(output)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(sections))
    return path
