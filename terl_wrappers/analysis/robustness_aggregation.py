"""Aggregates of the robustness CSV's rows: per-run means, normalized curves, performance kept.

The paper's two summaries of a robustness evaluation: :func:`normalized_curves` (each method's
return at each level, relative to its task's best unperturbed return, averaged over tasks) and
:func:`performance_kept` (each method's perturbed return as a percentage of its own unperturbed
return). The unperturbed rows (:data:`~terl_wrappers.analysis.robustness_store.BASELINE`) are
each perturbation's point at its identity level.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from terl_wrappers.analysis.perturbations import identity_level, ordered
from terl_wrappers.analysis.robustness_store import BASELINE, EpisodeResult, level_key
from terl_wrappers.analysis.stats import CONFIDENCE, average_ci


def run_means(results: Sequence[EpisodeResult]) -> dict[tuple[str, str, str, str, float], float]:
    """Mean return per ``(task, method, run, perturbation, level)`` over its episodes."""
    groups: dict[tuple[str, str, str, str, float], list[float]] = defaultdict(list)
    for r in results:
        key = (r.task, r.method, r.run, r.perturbation, level_key(r.level))
        groups[key].append(r.episode_return)
    return {key: float(np.mean(v)) for key, v in groups.items()}


def block_of(result: EpisodeResult) -> tuple[str, float]:
    """The ``(perturbation, level)`` block of a row, its level rounded as blocks are keyed."""
    return result.perturbation, level_key(result.level)


def evaluated_blocks(
    results: Sequence[EpisodeResult],
) -> dict[str, dict[tuple[str, float], frozenset[int]]]:
    """Per run, ``(perturbation, level)`` -> the episode numbers its rows hold.

    What each run's means are over: runs evaluated alike have the same blocks, each with the
    same episodes (episode ``i`` of every block is reset with the same seed).
    """
    episodes: dict[str, dict[tuple[str, float], set[int]]] = defaultdict(lambda: defaultdict(set))
    for r in results:
        episodes[r.run][block_of(r)].add(r.episode)
    return {
        run: {block: frozenset(e) for block, e in blocks.items()}
        for run, blocks in episodes.items()
    }


def _baselines(
    means: Mapping[tuple[str, str, str, str, float], float],
) -> dict[tuple[str, str, str], float]:
    return {
        (task, method, run): value
        for (task, method, run, pert, _), value in means.items()
        if pert == BASELINE
    }


def _levels(
    means: Mapping[tuple[str, str, str, str, float], float], perturbation: str
) -> list[float]:
    levels = {level for (_, _, _, pert, level) in means if pert == perturbation}
    identity = identity_level(perturbation)
    return sorted(levels if identity is None else levels | {identity})


def perturbations_of(results: Sequence[EpisodeResult]) -> list[str]:
    """The perturbations the results hold (not ``none``), in the registry's order.

    Names the registry does not know (a CSV of another tool) come last, sorted; they have no
    identity level, so their curves have no baseline point.
    """
    return ordered({r.perturbation for r in results} - {BASELINE})


def task_normalizers(results: Sequence[EpisodeResult]) -> dict[str, float]:
    """Per task, the best method's unperturbed mean return (mean over that method's runs).

    Raises:
        ValueError: If a task has no baseline rows, or its best baseline is not positive.
    """
    means = run_means(results)
    per_method: dict[tuple[str, str], list[float]] = defaultdict(list)
    for (task, method, _), value in _baselines(means).items():
        per_method[(task, method)].append(value)
    best: dict[str, float] = {}
    for (task, _), values in per_method.items():
        best[task] = max(best.get(task, -math.inf), float(np.mean(values)))
    for task in {r.task for r in results}:
        if task not in best:
            raise ValueError(
                f"task {task!r} has no unperturbed rows (perturbation 'none'): evaluate with the "
                "baseline to normalize"
            )
        if best[task] <= 0:
            raise ValueError(f"task {task!r}: the best unperturbed return {best[task]} is not > 0")
    return best


@dataclass(frozen=True)
class CurvePoint:
    """One point of an aggregated robustness curve."""

    level: float
    mean: float
    ci: float
    tasks: int


def normalized_curves(
    results: Sequence[EpisodeResult], confidence: float = CONFIDENCE
) -> dict[str, dict[str, list[CurvePoint]]]:
    """The paper's aggregate robustness curves: perturbation -> method -> points.

    Each run's mean return at a level is divided by its task's normalizer (the best method's
    unperturbed mean on that task, :func:`task_normalizers`); a method's point is the average over
    tasks of the mean over its runs, with the confidence interval of
    :func:`~terl_wrappers.analysis.stats.average_ci`. The point at the identity level (a scale
    of 1.0, else 0.0: :data:`~terl_wrappers.analysis.perturbations.IDENTITY_LEVELS`) is the
    baseline. A method is averaged over the tasks it has results for at that level (``tasks``
    says how many).
    """
    means = run_means(results)
    normalizers = task_normalizers(results)
    baselines = _baselines(means)
    perturbations = perturbations_of(results)
    methods = sorted({r.method for r in results})
    curves: dict[str, dict[str, list[CurvePoint]]] = {}
    for pert in perturbations:
        curves[pert] = {}
        for method in methods:
            points = []
            for level in _levels(means, pert):
                per_task: dict[str, list[float]] = defaultdict(list)
                if level == identity_level(pert):
                    items = list(baselines.items())
                else:
                    items = [
                        ((t, m, run), v)
                        for (t, m, run, p, lv), v in means.items()
                        if p == pert and lv == level
                    ]
                for (task, m, _), value in items:
                    if m == method:
                        per_task[task].append(value / normalizers[task])
                if per_task:
                    mean, ci = average_ci(list(per_task.values()), confidence)
                    points.append(CurvePoint(level, mean, ci, len(per_task)))
            if points:
                curves[pert][method] = points
    return curves


def performance_kept(
    results: Sequence[EpisodeResult], *, pooled: bool = False
) -> dict[str, dict[str, dict[float, float]]]:
    """The paper's "performance kept" tables: perturbation -> method -> level -> percent.

    Per method and task, ``100 * mean perturbed return / mean unperturbed return`` (means over
    the method's runs on the task), averaged over tasks (every task weighs the same). With
    ``pooled``, the ratio of the returns pooled over tasks instead (tasks with larger returns
    weigh more). Tasks without a positive baseline mean are left out.
    """
    means = run_means(results)
    baselines = _baselines(means)
    base_mean: dict[tuple[str, str], list[float]] = defaultdict(list)
    for (task, method, _), v in baselines.items():
        base_mean[(task, method)].append(v)
    table: dict[str, dict[str, dict[float, float]]] = {}
    for pert in perturbations_of(results):
        table[pert] = {}
        values: dict[tuple[str, float], dict[str, list[float]]] = defaultdict(
            lambda: defaultdict(list)
        )
        for (task, method, _, p, level), v in means.items():
            if p == pert:
                values[(method, level)][task].append(v)
        for (method, level), per_task in sorted(values.items()):
            ratios, num, den = [], 0.0, 0.0
            for task, vals in per_task.items():
                base = base_mean.get((task, method))
                if not base or np.mean(base) <= 0:
                    continue
                ratios.append(np.mean(vals) / np.mean(base))
                num, den = num + float(np.mean(vals)), den + float(np.mean(base))
            if ratios:
                kept = num / den if pooled else float(np.mean(ratios))
                table[pert].setdefault(method, {})[level] = 100.0 * kept
    return table
