"""Smoothness and predictability of action trajectories, by the measures of the literature.

Beside bzip2 size (the paper's) and bits per step (RPC's), researchers measure how smooth and
how regular a policy's actions are. Each measure here takes one episode's actions, shape
``(T, action_dim)``, in the normalized scale ``[-1, 1]`` (so that tasks compare), and the env's
control timestep ``dt`` in seconds where frequencies matter:

* ``caps_smoothness``: CAPS' frequency-weighted amplitude (Mysore et al., "Regularizing action
  policies for smooth control"), :math:`Sm = \\frac{2}{n} \\sum_{i=1}^{n} M_i f_i`, over the
  ``n`` bins of each dimension's real FFT from 0 to the Nyquist frequency ``1 / (2 dt)``, with
  ``M_i`` the single-sided amplitude (a sine of amplitude ``A`` has ``M = A`` at its frequency)
  and ``f_i`` in Hz; averaged over dimensions. Lower is smoother.
* ``mean_abs_delta``: :math:`\\overline{|a_t - a_{t-1}|}` over steps and dimensions.
* ``mean_abs_jerk``: :math:`\\overline{|a_t - 2 a_{t-1} + a_{t-2}|}`.
* ``high_frequency_share``: the share of each dimension's power (mean removed) above half the
  Nyquist frequency, averaged over dimensions that move (0 for an action that never changes).
* ``bzip2_bytes_per_step``, ``lz4_bytes_per_step``, ``zlib_bytes_per_step``: the compressed size
  of the actions rounded to ``decimals`` (the ``.npy`` of ``terl compress``), per step.
* ``periodicity_height`` and ``periodicity_lag``: the first peak of the actions'
  autocorrelation (the unbiased estimate, averaged over dimensions that move): the first lag
  ``k >= 1`` where it stops rising after having fallen, and its height. A sine of period ``P``
  steps peaks near ``P`` at a height near 1; white noise and a constant have height 0 (lag 0
  says no peak was found).

Example:
    >>> t = np.arange(400)
    >>> sine = np.sin(2 * np.pi * t / 40)[:, None]
    >>> m = action_metrics(sine, dt=0.025)
    >>> m["periodicity_lag"], round(m["periodicity_height"], 2)
    (40.0, 1.0)
    >>> round(m["caps_smoothness"], 4)  # 2 / n * 1.0 * 1 Hz, n = 201 bins
    0.01
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from terl_wrappers.analysis.compression import COMPRESSORS, PAPER_DECIMALS, npy_bytes
from terl_wrappers.analysis.runs import run_cells, run_fields

if TYPE_CHECKING:
    from terl_wrappers.analysis.runs import RunInfo

#: The high-frequency band starts at this fraction of the Nyquist frequency.
HIGH_FREQUENCY_FRACTION = 0.5
#: Compressors whose size per step is measured, in the CSV's order.
SMOOTHNESS_COMPRESSORS: tuple[str, ...] = ("bzip2", "lz4", "zlib")
#: The metrics, in the CSV's order, and whether lower means smoother / more predictable.
METRICS: dict[str, str] = {
    "caps_smoothness": "CAPS smoothness Sm (lower is smoother)",
    "mean_abs_delta": "mean |a_t - a_(t-1)| (lower is smoother)",
    "mean_abs_jerk": "mean |a_t - 2a_(t-1) + a_(t-2)| (lower is smoother)",
    "high_frequency_share": "power share above half the Nyquist frequency (lower is smoother)",
    **{
        f"{name}_bytes_per_step": f"{name} bytes per step of the rounded actions (lower is simpler)"
        for name in SMOOTHNESS_COMPRESSORS
    },
    "periodicity_height": "height of the first autocorrelation peak (higher is more periodic)",
    "periodicity_lag": "lag of the first autocorrelation peak, in steps (0: none)",
}
#: The CSV's columns, in order.
COLUMNS: tuple[str, ...] = ("run", "task", "method", "seed", "episode", "length", "dt", *METRICS)


def _actions(actions: np.ndarray) -> np.ndarray:
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or len(a) < 3:
        raise ValueError(f"actions must be (T, action_dim) with T >= 3, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("actions hold NaN or inf")
    return a


def _check_dt(dt: float) -> float:
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
    return float(dt)


def caps_smoothness(actions: np.ndarray, dt: float) -> float:
    """CAPS' :math:`Sm = \\frac{2}{n} \\sum_i M_i f_i`, averaged over action dimensions.

    Example:
        >>> round(caps_smoothness(np.ones((100, 2)), dt=0.01), 6)  # a constant: only DC
        0.0
    """
    a, dt = _actions(actions), _check_dt(dt)
    steps = len(a)
    amplitude = np.abs(np.fft.rfft(a, axis=0)) / steps
    amplitude[1:] *= 2  # single-sided: the negative frequencies' half folded in
    if steps % 2 == 0:
        amplitude[-1] /= 2  # the Nyquist bin has no mirror
    frequencies = np.fft.rfftfreq(steps, d=dt)
    bins = len(frequencies)
    return float(np.mean(2.0 / bins * (amplitude * frequencies[:, None]).sum(axis=0)))


def mean_abs_delta(actions: np.ndarray) -> float:
    """Mean absolute change between consecutive actions."""
    return float(np.abs(np.diff(_actions(actions), axis=0)).mean())


def mean_abs_jerk(actions: np.ndarray) -> float:
    """Mean absolute second difference of the actions."""
    return float(np.abs(np.diff(_actions(actions), n=2, axis=0)).mean())


def _moving(a: np.ndarray) -> np.ndarray:
    centered = a - a.mean(axis=0)
    return centered[:, centered.std(axis=0) > 1e-12]


def high_frequency_share(actions: np.ndarray, fraction: float = HIGH_FREQUENCY_FRACTION) -> float:
    """Share of the power above ``fraction`` of the Nyquist frequency (mean over moving dims).

    Example:
        >>> noise = np.random.default_rng(0).normal(size=(4000, 3))
        >>> round(high_frequency_share(noise), 1)  # white noise: flat spectrum
        0.5
    """
    if not 0 < fraction < 1:
        raise ValueError(f"fraction must be in (0, 1), got {fraction}")
    moving = _moving(_actions(actions))
    if moving.shape[1] == 0:
        return 0.0
    power = np.abs(np.fft.rfft(moving, axis=0)) ** 2
    relative = np.fft.rfftfreq(len(moving)) / 0.5  # 1.0 at the Nyquist frequency
    return float(np.mean(power[relative > fraction].sum(axis=0) / power.sum(axis=0)))


def bytes_per_step(actions: np.ndarray, algorithm: str, decimals: int = PAPER_DECIMALS) -> float:
    """Compressed size of the rounded actions' ``.npy``, per step."""
    a = _actions(actions)
    if algorithm not in COMPRESSORS:
        raise ValueError(f"unknown algorithm {algorithm!r}; choose from {', '.join(COMPRESSORS)}")
    return len(COMPRESSORS[algorithm](npy_bytes(a, decimals))) / len(a)


def autocorrelation(actions: np.ndarray) -> np.ndarray:
    """Unbiased autocorrelation at lags ``0 .. T // 2``, averaged over dimensions that move.

    All zeros past lag 0 when no dimension moves (a constant action).
    """
    moving = _moving(_actions(actions))
    steps = len(moving)
    lags = steps // 2 + 1
    if moving.shape[1] == 0:
        return np.concatenate([[1.0], np.zeros(lags - 1)])
    # Through the FFT, zero-padded so that the correlation does not wrap around.
    spectrum = np.fft.rfft(moving, n=2 * steps, axis=0)
    raw = np.fft.irfft(np.abs(spectrum) ** 2, axis=0)[:lags]
    unbiased = raw / (steps - np.arange(lags))[:, None]
    return (unbiased / unbiased[0]).mean(axis=1)


def first_peak(correlation: np.ndarray) -> tuple[int, float]:
    """``(lag, height)`` of the first peak after the autocorrelation has fallen; ``(0, 0.0)``.

    Example:
        >>> first_peak(np.cos(2 * np.pi * np.arange(50) / 10))
        (10, 1.0)
    """
    r = np.asarray(correlation, dtype=np.float64)
    falling = True
    for k in range(1, len(r) - 1):
        if falling and r[k] < r[k - 1]:
            continue
        falling = False
        if r[k] >= r[k + 1] and r[k] > 0:
            return k, float(r[k])
    return 0, 0.0


def action_metrics(
    actions: np.ndarray, dt: float, decimals: int = PAPER_DECIMALS
) -> dict[str, float]:
    """Every measure of :data:`METRICS` for one episode's actions.

    Args:
        actions: Shape ``(T, action_dim)`` (or ``(T,)``), ``T >= 3``, finite.
        dt: The env's control timestep in seconds.
        decimals: Rounding before compression.

    Raises:
        ValueError: If the actions are too short, not 2-D, or not finite, or ``dt`` is not
            positive.
    """
    a = _actions(actions)
    lag, height = first_peak(autocorrelation(a))
    return {
        "caps_smoothness": caps_smoothness(a, dt),
        "mean_abs_delta": mean_abs_delta(a),
        "mean_abs_jerk": mean_abs_jerk(a),
        "high_frequency_share": high_frequency_share(a),
        **{
            f"{name}_bytes_per_step": bytes_per_step(a, name, decimals)
            for name in SMOOTHNESS_COMPRESSORS
        },
        "periodicity_height": height,
        "periodicity_lag": float(lag),
    }


@dataclass(frozen=True)
class SmoothnessResult:
    """One row of the smoothness CSV: one episode of one run."""

    run: str
    task: str
    method: str
    seed: int | None
    episode: int
    length: int
    dt: float
    values: dict[str, float]

    def to_row(self) -> list[str]:
        head = [*run_cells(self), str(self.episode), str(self.length), repr(self.dt)]
        return head + [repr(float(self.values[name])) for name in METRICS]

    @classmethod
    def from_row(cls, row: dict[str, str]) -> SmoothnessResult:
        return cls(
            **run_fields(row),
            episode=int(row["episode"]),
            length=int(row["length"]),
            dt=float(row["dt"]),
            values={name: float(row[name]) for name in METRICS},
        )


def write_smoothness(results: Iterable[SmoothnessResult], path: str | os.PathLike[str]) -> Path:
    """Write the rows to a CSV (atomically) and return its path."""
    from terl_wrappers.io import write_csv_rows

    return write_csv_rows(path, COLUMNS, (r.to_row() for r in results))


def read_smoothness(path: str | os.PathLike[str]) -> list[SmoothnessResult]:
    """Read a CSV written by :func:`write_smoothness`.

    Raises:
        FileNotFoundError: If there is no such file.
        ValueError: If it is not a smoothness CSV (its columns differ).
    """
    from terl_wrappers.io import read_csv_rows

    rows = read_csv_rows(path, COLUMNS, "smoothness", written_by="terl smoothness")
    return [SmoothnessResult.from_row(row) for row in rows]


def episode_results(
    run: str,
    task: str,
    method: str,
    seed: int | None,
    episodes: Sequence[np.ndarray],
    dt: float,
    decimals: int = PAPER_DECIMALS,
) -> list[SmoothnessResult]:
    """One :class:`SmoothnessResult` per episode's actions (episodes shorter than 3 skipped)."""
    return [
        SmoothnessResult(run, task, method, seed, i, len(a), dt, action_metrics(a, dt, decimals))
        for i, a in enumerate(episodes)
        if len(a) >= 3
    ]


def control_timestep(env_id: str) -> float:
    """The task's control timestep in seconds (``env.unwrapped.dt``: DMC and Gymnasium MuJoCo).

    Raises:
        ValueError: If the env has no positive ``dt``.
    """
    from terl_wrappers.envs import make_env

    env = make_env(env_id, record_statistics=False)
    try:
        dt = getattr(env.unwrapped, "dt", None)
    finally:
        env.close()
    if not isinstance(dt, int | float) or not dt > 0:
        raise ValueError(f"{env_id} has no control timestep (env.unwrapped.dt): got {dt!r}")
    return float(dt)


def measure_smoothness(
    runs: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str] = "smoothness.csv",
    *,
    decimals: int = PAPER_DECIMALS,
    on_bad_run: Callable[[RunInfo, Exception], None] | None = None,
) -> Path:
    """Every measure of :data:`METRICS` for every episode of every run's final evaluation.

    The actions of ``eval_trajectories.npz`` are brought to ``[-1, 1]`` with the task's action
    bounds before measuring, so that tasks and methods compare.

    Args:
        runs: Run folders, or folders above them.
        output: The CSV (overwritten, atomically).
        decimals: Rounding of the actions before compression.
        on_bad_run: Called with a run whose trajectories cannot be read or measured and the
            error; that run is then left out. ``None``: the error is raised.

    Returns:
        The CSV's path.

    Raises:
        FileNotFoundError: If a path holds no run with ``eval_trajectories.npz``.
    """
    from terl_wrappers.analysis.runs import (
        TRAJECTORIES_FILE,
        find_runs,
        read_trajectories,
        skipping_bad_runs,
    )
    from terl_wrappers.envs import make_env
    from terl_wrappers.spaces import ActionNormalizer

    timesteps: dict[str, tuple[float, ActionNormalizer]] = {}

    def measure(run: RunInfo) -> list[SmoothnessResult]:
        _, actions, lengths = read_trajectories(run.trajectories_path)
        if not run.env_id:
            raise ValueError(f"{run.folder}: the run's task is unknown (no env_id)")
        if run.env_id not in timesteps:
            env = make_env(run.env_id, record_statistics=False)
            normalizer = ActionNormalizer(env.action_space)
            env.close()
            timesteps[run.env_id] = (control_timestep(run.env_id), normalizer)
        dt, normalizer = timesteps[run.env_id]
        lengths = np.asarray(lengths, dtype=np.int64).reshape(-1)
        if lengths.sum() != len(actions):
            raise ValueError(f"episode lengths sum to {lengths.sum()}, not {len(actions)}")
        normalized = normalizer.batch(actions).astype(np.float64)
        episodes = np.split(normalized, np.cumsum(lengths)[:-1])
        return episode_results(run.run, run.task, run.method, run.seed, episodes, dt, decimals)

    found = find_runs(runs, needs=TRAJECTORIES_FILE)
    rows = [
        row for _, measured in skipping_bad_runs(found, measure, on_bad_run) for row in measured
    ]
    return write_smoothness(rows, output)


def run_means(
    results: Sequence[SmoothnessResult],
) -> dict[tuple[str, str, str, int | None], dict[str, float]]:
    """Each run's mean of every measure over its episodes.

    Returns:
        ``(task, method, run, seed) -> measure -> mean``, runs in the order they first appear.

    Example:
        >>> rows = [
        ...     SmoothnessResult("r1", "walker-walk", "sac", 1, e, 10, 0.025,
        ...                      dict.fromkeys(METRICS, float(e)))
        ...     for e in (0, 1)
        ... ]
        >>> run_means(rows)[("walker-walk", "sac", "r1", 1)]["caps_smoothness"]
        0.5
    """
    episodes: dict[tuple[str, str, str, int | None], list[SmoothnessResult]] = defaultdict(list)
    for r in results:
        episodes[(r.task, r.method, r.run, r.seed)].append(r)
    return {
        key: {name: float(np.mean([r.values[name] for r in rows])) for name in METRICS}
        for key, rows in episodes.items()
    }


Summary = dict[str, dict[str, dict[str, tuple[float, float, int]]]]
"""Metric -> task -> method -> ``(mean over runs, CI half-width, runs)``."""


def smoothness_summary(
    results: Sequence[SmoothnessResult], confidence: float | None = None
) -> Summary:
    """Each measure's mean over runs with its confidence interval, per task and method.

    A run's value is the mean over its episodes; the interval (Student t) is over runs (seeds),
    ``nan`` for a single run.

    Args:
        results: Rows of a smoothness CSV.
        confidence: Level of the intervals (``None``: 90%, the project's default).

    Example:
        >>> rows = [
        ...     SmoothnessResult(f"r{s}", "walker-walk", "sac", s, 0, 10, 0.025,
        ...                      dict.fromkeys(METRICS, float(s)))
        ...     for s in (1, 2, 3)
        ... ]
        >>> mean, half, runs = smoothness_summary(rows)["mean_abs_delta"]["walker-walk"]["sac"]
        >>> mean, round(half, 2), runs  # t(0.95, 2) * 1 / sqrt(3)
        (2.0, 1.69, 3)
    """
    from terl_wrappers.analysis.stats import CONFIDENCE, mean_ci

    level = CONFIDENCE if confidence is None else confidence
    summary: Summary = {name: defaultdict(dict) for name in METRICS}
    groups: dict[tuple[str, str], list[dict[str, float]]] = defaultdict(list)
    for (task, method, _, _), means in run_means(results).items():
        groups[(task, method)].append(means)
    for (task, method), runs in groups.items():
        for name in METRICS:
            mean, half = mean_ci([means[name] for means in runs], level)
            summary[name][task][method] = (float(mean), float(half), len(runs))
    return {name: dict(per_task) for name, per_task in summary.items()}


def summarize_smoothness(
    results: Sequence[SmoothnessResult], confidence: float | None = None
) -> str:
    """A Markdown table: per task and method, each measure's mean over runs ± 90% CI.

    A run's value is the mean over its episodes; the interval is over runs (seeds); see
    :func:`smoothness_summary`.
    """
    from terl_wrappers.analysis.runs import order_methods, order_tasks, task_label

    summary = smoothness_summary(results, confidence)
    first = summary[next(iter(METRICS))]
    header = ["task", "method", "runs", *METRICS]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for task in order_tasks(first):
        for method in order_methods(first[task]):
            cells = []
            for name in METRICS:
                mean, half, _ = summary[name][task][method]
                cells.append(f"{mean:.3g}" + ("" if math.isnan(half) else f" ± {half:.2g}"))
            runs = first[task][method][2]
            lines.append(
                f"| {task_label(task)} | `{method}` | {runs} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines) + "\n"
