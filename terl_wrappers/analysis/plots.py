"""Figures: learning and robustness curves, action trajectories, compression and smoothness bars.

Every function writes one figure in each of ``formats`` (PNG and SVG by default) next to
``output`` (its suffix, if any, is replaced) and returns the paths written. Figures are drawn
with matplotlib's object-oriented API on the Agg canvas, so no display is needed and the
process's pyplot backend is left alone. Colours are fixed per method across figures.
"""

from __future__ import annotations

import math
import os
import warnings
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter

from terl_wrappers.analysis.compression import CompressionResult, summarize_compression
from terl_wrappers.analysis.perturbations import PERTURBATIONS, identity_level
from terl_wrappers.analysis.robustness_aggregation import normalized_curves
from terl_wrappers.analysis.robustness_store import EpisodeResult
from terl_wrappers.analysis.runs import (
    TRAJECTORIES_FILE,
    RunInfo,
    find_runs,
    method_label,
    order_methods,
    order_tasks,
    read_trajectories,
    task_label,
)
from terl_wrappers.analysis.stats import CONFIDENCE, mean_ci

if TYPE_CHECKING:
    from terl_wrappers.analysis.smoothness import SmoothnessResult

#: Output formats written by default.
FORMATS: tuple[str, ...] = ("png", "svg")
#: Fixed colours of the paper's methods (others take matplotlib's tab10 colours in order).
METHOD_COLORS: dict[str, str] = {
    "sac_terl": "#d62728",
    "sac_rpc": "#1f77b4",
    "rpc_orig": "#17becf",
    "sac_lzsac": "#2ca02c",
    "sac": "#7f7f7f",
}
_EXTRA_COLORS = ("#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#000000")
#: Axis titles of the perturbations (a name not in the registry is its own title).
PERTURBATION_LABELS: dict[str, str] = {name: p.label for name, p in PERTURBATIONS.items()}
#: Panel titles of the perturbations.
PERTURBATION_TITLES: dict[str, str] = {name: p.title for name, p in PERTURBATIONS.items()}


def method_colors(methods: Sequence[str]) -> dict[str, str]:
    """A colour per method: the paper's methods fixed, the others in a fixed sequence."""
    colors, extra = {}, iter(_EXTRA_COLORS * (len(methods) // len(_EXTRA_COLORS) + 1))
    for method in order_methods(methods):
        colors[method] = METHOD_COLORS.get(method) or next(extra)
    return colors


#: The dates an SVG or PDF would record, left out, and a fixed salt for the SVG's element ids:
#: the same data give the same file, so a regenerated figure changes only when its data do.
_NO_DATES = {"svg": {"Date": None}, "pdf": {"CreationDate": None}}
_SVG_SALT = "terl-wrappers"


def _save(fig: Figure, output: str | os.PathLike[str], formats: Sequence[str]) -> list[Path]:
    if not formats:
        raise ValueError("formats must name at least one format (png, svg, pdf)")
    base = Path(output)
    if base.suffix.lower() in (".png", ".svg", ".pdf", ".jpg"):
        base = base.with_suffix("")
    base.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in formats:
        path = base.with_name(f"{base.name}.{fmt}")
        with matplotlib.rc_context({"svg.hashsalt": _SVG_SALT}):
            fig.savefig(path, dpi=150, bbox_inches="tight", metadata=_NO_DATES.get(fmt))
        paths.append(path)
    return paths


def _steps_formatter(x: float, _: Any) -> str:
    if abs(x) >= 1e6:
        return f"{x / 1e6:g}M"
    if abs(x) >= 1e3:
        return f"{x / 1e3:g}k"
    return f"{x:g}"


def _grid(n: int, max_cols: int = 3) -> tuple[int, int]:
    cols = min(n, max_cols)
    return math.ceil(n / cols), cols


# ------------------------------------------------------------------------------ learning curves
def read_scalars(folder: str | os.PathLike[str], tag: str) -> tuple[np.ndarray, np.ndarray]:
    """Steps and values of one TensorBoard scalar of a run folder (the last value per step).

    Raises:
        KeyError: If the run has no such scalar.
    """
    from tensorboard.backend.event_processing import event_accumulator

    acc = event_accumulator.EventAccumulator(str(folder), size_guidance={"scalars": 0})
    acc.Reload()
    if tag not in acc.Tags().get("scalars", []):
        raise KeyError(f"{folder} has no scalar {tag!r}; it has {acc.Tags().get('scalars')}")
    by_step = {int(e.step): float(e.value) for e in acc.Scalars(tag)}
    steps = np.array(sorted(by_step), dtype=np.int64)
    return steps, np.array([by_step[s] for s in steps])


def learning_curves(
    runs: Sequence[RunInfo], tag: str = "eval/return", confidence: float = CONFIDENCE
) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, int]]]:
    """``{task: {method: (steps, mean, ci, seeds)}}`` over the runs' seeds.

    Seeds logged at the same steps are averaged as they are; otherwise every seed is linearly
    interpolated onto the union of their steps within the range all of them cover. Runs without
    the scalar are skipped with a warning.

    Raises:
        ValueError: If no run has the scalar.
    """
    curves: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
    missing = []
    for run in runs:
        try:
            series = read_scalars(run.folder, tag)
        except KeyError:
            missing.append(run.run)
            continue
        curves[(run.task, run.method)].append(series)
    if not curves:
        raise ValueError(f"no run has the scalar {tag!r}")
    if missing:
        warnings.warn(
            f"{len(missing)} run(s) without the scalar {tag!r} left out: {', '.join(missing)}",
            stacklevel=2,
        )
    out: dict[str, dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, int]]] = defaultdict(dict)
    for (task, method), series in curves.items():
        if all(np.array_equal(series[0][0], s) for s, _ in series):
            grid, values = series[0][0], np.stack([v for _, v in series])
        else:
            start = max(s[0] for s, _ in series)
            stop = min(s[-1] for s, _ in series)
            grid = np.unique(np.concatenate([s for s, _ in series]))
            grid = grid[(grid >= start) & (grid <= stop)]
            values = np.stack([np.interp(grid, s, v) for s, v in series])
        mean = values.mean(axis=0)
        ci = np.array([mean_ci(values[:, i], confidence)[1] for i in range(values.shape[1])])
        out[task][method] = (grid, mean, ci, len(series))
    return dict(out)


def plot_learning_curves(
    runs: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str] = "learning_curves",
    *,
    tag: str = "eval/return",
    confidence: float = CONFIDENCE,
    formats: Sequence[str] = FORMATS,
) -> list[Path]:
    """Learning curves from TensorBoard logs: one panel per task, mean and CI over seeds.

    Args:
        runs: Run folders, or folders above them (searched for TensorBoard event files).
        output: Path of the figure, without suffix (``figures/learning_curves``).
        tag: The scalar to plot (``eval/return``; ``charts/episodic_return`` for training
            returns).
        confidence: Level of the shaded interval (Student t over seeds).
        formats: File formats to write.

    Raises:
        FileNotFoundError: If a path does not exist or holds no TensorBoard logs.
        ValueError: If no run logged ``tag``.
    """
    data = learning_curves(find_runs(runs, needs="events"), tag, confidence)
    tasks = order_tasks(data)
    methods = order_methods({m for per in data.values() for m in per})
    colors = method_colors(methods)
    rows, cols = _grid(len(tasks))
    fig = Figure(figsize=(4.6 * cols, 3.4 * rows + 0.7), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax, task in zip(axes, tasks, strict=False):
        for method in methods:
            if method not in data[task]:
                continue
            steps, mean, ci, n = data[task][method]
            label = f"{method_label(method)} (n={n})"
            ax.plot(steps, mean, color=colors[method], lw=1.8, label=label)
            if np.isfinite(ci).any():
                ax.fill_between(steps, mean - ci, mean + ci, color=colors[method], alpha=0.2, lw=0)
        ax.set_title(task_label(task))
        ax.set_xlabel("Environment steps")
        ax.set_ylabel("Evaluation return" if tag == "eval/return" else tag)
        ax.xaxis.set_major_formatter(FuncFormatter(_steps_formatter))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    for ax in axes[len(tasks) :]:
        ax.set_visible(False)
    fig.suptitle(f"Learning curves: mean and {confidence:.0%} CI over seeds ({tag})")
    return _save(fig, output, formats)


# ---------------------------------------------------------------------------- robustness curves
def plot_robustness(
    results: Sequence[EpisodeResult] | str | os.PathLike[str],
    output: str | os.PathLike[str] = "robustness",
    *,
    confidence: float = CONFIDENCE,
    formats: Sequence[str] = FORMATS,
) -> list[Path]:
    """The paper's aggregate robustness figure: one panel per perturbation.

    Each run's return is normalized by its task's best method (unperturbed), then averaged over
    seeds and tasks (:func:`~terl_wrappers.analysis.robustness_aggregation.normalized_curves`);
    error bars are the ``confidence`` interval. The x axis is the perturbation's level; the
    unperturbed point sits at its identity level (a scale of 1.0, else 0.0, from
    :data:`~terl_wrappers.analysis.perturbations.PERTURBATIONS`), marked by a dotted line. Up to
    four panels a row, in the registry's order.

    Args:
        results: Rows of a robustness CSV, or the CSV's path.
        output: Path of the figure, without suffix.
        confidence: Level of the error bars.
        formats: File formats to write.
    """
    if isinstance(results, str | os.PathLike):
        from terl_wrappers.analysis.robustness_store import read_results

        results = read_results(results)
    curves = normalized_curves(results, confidence)
    if not curves:
        raise ValueError(
            "the results hold no perturbed rows (only perturbation 'none'): evaluate some "
            "perturbation (terl evaluate --perturbations ...)"
        )
    methods = order_methods({m for per in curves.values() for m in per})
    colors = method_colors(methods)
    n_tasks = len({r.task for r in results})
    rows, cols = _grid(len(curves), max_cols=4)
    fig = Figure(figsize=(4.8 * cols, 4.0 * rows), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axes[len(curves) :]:
        ax.set_visible(False)
    for ax, (pert, per_method) in zip(axes, curves.items(), strict=False):
        for i, method in enumerate(m for m in methods if m in per_method):
            points = per_method[method]
            x = np.array([p.level for p in points])
            y = np.array([p.mean for p in points])
            err = np.array([p.ci for p in points])
            err = np.where(np.isfinite(err), err, 0.0)
            # A small horizontal offset per method keeps overlapping error bars apart.
            span = (x.max() - x.min()) if len(x) > 1 else 1.0
            offset = (i - (len(methods) - 1) / 2) * 0.008 * span
            ax.errorbar(
                x + offset,
                y,
                yerr=err,
                color=colors[method],
                marker="o",
                ms=4,
                lw=1.6,
                capsize=3,
                label=method_label(method),
            )
        identity = identity_level(pert)
        if identity is not None:
            ax.axvline(identity, color="black", lw=0.8, ls=":", alpha=0.6)
        ax.set_title(PERTURBATION_TITLES.get(pert, pert))
        ax.set_xlabel(PERTURBATION_LABELS.get(pert, f"{pert} level"))
        ax.set_ylabel("Normalized return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(
        f"Zero-shot robustness: return / best method's unperturbed return, mean and "
        f"{confidence:.0%} CI over seeds and {n_tasks} task{'s' if n_tasks != 1 else ''}"
    )
    return _save(fig, output, formats)


# -------------------------------------------------------------------------- action trajectories
def plot_action_trajectories(
    runs: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str] = "action_trajectories",
    *,
    dims: Sequence[int] | None = None,
    steps: int = 250,
    episode: int = 0,
    formats: Sequence[str] = FORMATS,
) -> list[Path]:
    """Actions over time of each method side by side (the paper's action-sequence figure).

    One column per method, one row per action dimension, from each run's
    ``eval_trajectories.npz`` (its ``episode``-th evaluation episode). With several runs of a
    method, the one with the lowest seed is shown.

    Args:
        runs: Run folders (one task), or a folder above them.
        output: Path of the figure, without suffix.
        dims: Action dimensions to show (default: the first three).
        steps: Steps to show from the start of the episode.
        episode: Which evaluation episode.
        formats: File formats to write.

    Raises:
        FileNotFoundError: If a path holds no ``eval_trajectories.npz``.
        ValueError: If the runs are of several tasks, or ``dims``/``episode`` are out of range.
    """
    found = find_runs(runs, needs=TRAJECTORIES_FILE)
    tasks = {r.task for r in found}
    if len(tasks) != 1:
        raise ValueError(f"action trajectories compare methods on one task; got {sorted(tasks)}")
    if steps < 1:
        raise ValueError(f"steps must be positive, got {steps}")
    by_method: dict[str, RunInfo] = {}
    for run in sorted(found, key=lambda r: (r.seed is None, r.seed or 0, r.run)):
        by_method.setdefault(run.method, run)
    methods = order_methods(by_method)
    colors = method_colors(methods)
    actions: dict[str, np.ndarray] = {}
    for method in methods:
        path = by_method[method].trajectories_path
        _, recorded, lengths = read_trajectories(path)
        lengths = np.asarray(lengths, dtype=np.int64).reshape(-1)
        if not 0 <= episode < len(lengths):
            raise ValueError(f"episode {episode} out of range: {path} has {len(lengths)} episodes")
        start = int(lengths[:episode].sum())
        actions[method] = recorded[start : start + lengths[episode]][:steps]
    action_dim = min(a.shape[1] for a in actions.values())
    dims = list(range(min(3, action_dim))) if dims is None else list(dims)
    if not dims or any(not 0 <= d < action_dim for d in dims):
        raise ValueError(f"dims must be in [0, {action_dim}), got {dims}")
    fig = Figure(figsize=(3.6 * len(methods) + 0.6, 1.9 * len(dims) + 0.9), layout="constrained")
    axes = fig.subplots(len(dims), len(methods), squeeze=False, sharex=True, sharey="row")
    for col, method in enumerate(methods):
        a = actions[method]
        for row, d in enumerate(dims):
            ax = axes[row, col]
            ax.plot(np.arange(len(a)), a[:, d], color=colors[method], lw=1.2)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(f"{method_label(method)} (seed {by_method[method].seed})")
            if col == 0:
                ax.set_ylabel(f"action[{d}]")
            if row == len(dims) - 1:
                ax.set_xlabel("Time step")
    task = next(iter(tasks))
    fig.suptitle(f"Action trajectories on {task_label(task)} (evaluation episode {episode})")
    return _save(fig, output, formats)


# ----------------------------------------------------------------------------- compression bars
def plot_compression(
    results: Sequence[CompressionResult] | str | os.PathLike[str],
    output: str | os.PathLike[str] = "compression",
    *,
    confidence: float = CONFIDENCE,
    formats: Sequence[str] = FORMATS,
) -> list[Path]:
    """Normalized compressed trajectory size per method: per task, and averaged over tasks.

    Sizes are normalized per task by the largest method (1.0 = least compressible); lower bars
    are more compressible, i.e. simpler behaviour. Error bars: ``confidence`` intervals over
    seeds (per task) and over seeds and tasks (average).

    Args:
        results: Rows of a compression CSV, or the CSV's path.
        output: Path of the figure, without suffix.
        confidence: Level of the error bars.
        formats: File formats to write.
    """
    if isinstance(results, str | os.PathLike):
        from terl_wrappers.analysis.compression import read_compression

        results = read_compression(results)
    if not results:
        raise ValueError("no compression results to plot")
    summary = summarize_compression(results, confidence)
    tasks = order_tasks(t for t in summary if t != "all")
    methods = order_methods({m for per in summary.values() for m in per})
    colors = method_colors(methods)
    algorithm = results[0].algorithm
    width = 0.8 / len(methods)
    fig = Figure(figsize=(max(9.0, 1.4 * len(tasks) * max(1, len(methods) / 3) + 4.5), 4.4))
    gs = fig.add_gridspec(1, 2, width_ratios=[max(len(tasks), 1.5), 1.2])
    ax_tasks, ax_all = fig.add_subplot(gs[0]), fig.add_subplot(gs[1])
    for i, method in enumerate(methods):
        offsets = np.arange(len(tasks)) + (i - (len(methods) - 1) / 2) * width
        means = [summary[t].get(method, (np.nan, np.nan))[0] for t in tasks]
        errs = [summary[t].get(method, (np.nan, np.nan))[1] for t in tasks]
        errs = np.where(np.isfinite(errs), errs, 0.0)
        ax_tasks.bar(
            offsets,
            means,
            width,
            yerr=errs,
            capsize=3,
            color=colors[method],
            label=method_label(method),
        )
        mean, ci = summary["all"].get(method, (np.nan, np.nan))
        ax_all.bar(
            i, mean, 0.7, yerr=ci if np.isfinite(ci) else 0.0, capsize=4, color=colors[method]
        )
    ax_tasks.set_xticks(np.arange(len(tasks)), [task_label(t) for t in tasks])
    ax_tasks.set_title("Per task")
    ax_tasks.set_ylabel(f"Normalized compressed size ({algorithm})")
    ax_tasks.legend(fontsize=8, loc="upper center", ncols=len(methods), frameon=False)
    ax_all.set_xticks(np.arange(len(methods)), [method_label(m) for m in methods])
    ax_all.set_title(f"Average over {len(tasks)} task{'s' if len(tasks) != 1 else ''}")
    tops = [m + (c if np.isfinite(c) else 0.0) for per in summary.values() for m, c in per.values()]
    for ax in (ax_tasks, ax_all):
        ax.set_ylim(0, max(1.25, 1.05 * max(tops) + 0.1))
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(
        f"Trajectory compressibility: size / largest method per task, mean and {confidence:.0%} "
        "CI\n(lower = more compressible = simpler behaviour)"
    )
    fig.set_layout_engine("constrained")
    return _save(fig, output, formats)


# ------------------------------------------------------------------------------ smoothness bars
#: Panel titles of the smoothness measures.
SMOOTHNESS_TITLES: dict[str, str] = {
    "caps_smoothness": "CAPS smoothness Sm",
    "mean_abs_delta": "Mean |a_t − a_t−1|",
    "mean_abs_jerk": "Mean |a_t − 2a_t−1 + a_t−2|",
    "high_frequency_share": "Power above half Nyquist",
    "bzip2_bytes_per_step": "bzip2 bytes per step",
    "lz4_bytes_per_step": "lz4 bytes per step",
    "zlib_bytes_per_step": "zlib bytes per step",
    "periodicity_height": "Autocorrelation peak height",
    "periodicity_lag": "Autocorrelation peak lag (steps)",
}


def plot_smoothness(
    results: Sequence[SmoothnessResult] | str | os.PathLike[str],
    output: str | os.PathLike[str] = "smoothness",
    *,
    metrics: Sequence[str] | None = None,
    confidence: float = CONFIDENCE,
    formats: Sequence[str] = FORMATS,
) -> list[Path]:
    """Smoothness of the evaluation actions: one bar chart per measure, a bar per method.

    Each panel is one measure of :data:`~terl_wrappers.analysis.smoothness.METRICS`; bars are
    grouped by task, one per method, at the mean over runs of each run's mean over its episodes
    (:func:`~terl_wrappers.analysis.smoothness.smoothness_summary`), with ``confidence``
    interval whiskers over runs (none for a single run). The panel's title says which way is
    smoother.

    Args:
        results: Rows of a smoothness CSV (``terl smoothness``), or the CSV's path.
        output: Path of the figure, without suffix.
        metrics: The measures to show (default: all of them).
        confidence: Level of the whiskers.
        formats: File formats to write.

    Raises:
        ValueError: If there are no rows, or ``metrics`` names an unknown measure.
    """
    from terl_wrappers.analysis.smoothness import METRICS, read_smoothness, smoothness_summary

    if isinstance(results, str | os.PathLike):
        results = read_smoothness(results)
    if not results:
        raise ValueError("no smoothness results to plot (the CSV has no rows)")
    names = list(METRICS) if metrics is None else list(metrics)
    unknown = [n for n in names if n not in METRICS]
    if unknown or not names:
        raise ValueError(f"unknown smoothness metrics {unknown}; known: {', '.join(METRICS)}")
    summary = smoothness_summary(results, confidence)
    tasks = order_tasks({t for per_task in summary.values() for t in per_task})
    methods = order_methods({m for per in summary[names[0]].values() for m in per})
    colors = method_colors(methods)
    rows, cols = _grid(len(names), max_cols=4)
    fig = Figure(
        figsize=(max(3.6, 1.0 + 0.5 * len(methods) * len(tasks)) * cols, 3.2 * rows + 0.8),
        layout="constrained",
    )
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    width = 0.8 / len(methods)
    for ax, name in zip(axes, names, strict=False):
        for i, method in enumerate(methods):
            stats = [summary[name].get(t, {}).get(method, (np.nan, np.nan, 0)) for t in tasks]
            offsets = np.arange(len(tasks)) + (i - (len(methods) - 1) / 2) * width
            errs = np.array([s[1] for s in stats])
            ax.bar(
                offsets,
                [s[0] for s in stats],
                width,
                yerr=np.where(np.isfinite(errs), errs, 0.0),
                capsize=3,
                color=colors[method],
                label=method_label(method),
            )
        ax.set_xticks(np.arange(len(tasks)), [task_label(t) for t in tasks])
        reading = METRICS[name].rsplit("(", 1)[-1].rstrip(")") if "(" in METRICS[name] else ""
        title = SMOOTHNESS_TITLES.get(name, name)
        ax.set_title(f"{title}\n({reading})" if reading else title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    # One legend for every panel, below them, where it hides no bar.
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(methods), fontsize=9)
    runs = len({r.run for r in results})
    fig.suptitle(
        f"Smoothness of the evaluation actions (in [-1, 1]): mean and {confidence:.0%} CI over "
        f"runs ({runs} run{'s' if runs != 1 else ''})"
    )
    return _save(fig, output, formats)
