"""Trajectory compressibility, the paper's measure of how simple (periodic) behaviour is.

The protocol (paper, "Policy Visualization"): roll out the policy, round the state-action
trajectory to one decimal, save it as ``.npy``, compress it with bzip2; report the size in bytes,
normalized per task by the largest size among the methods. Repetitive, cyclic behaviour
compresses well, erratic behaviour does not.

Choices the paper leaves open, made here:

* one trajectory is one episode: the array ``[states | actions]`` of shape
  ``(T, obs_dim + action_dim)`` (the state each action was chosen on, the action in the env's
  scale), cast to float64 (numpy's default float) *before* rounding, so that every value is the
  float64 nearest to a multiple of 0.1; saved with :func:`numpy.save` (its 128-byte header
  included) into memory, not to disk;
* a run's size is the mean over its episodes; the normalizer of a task is the largest mean over
  the methods of their runs' sizes, so the least compressible method scores 1.0 on each task;
* bzip2 at level 9 (Python's :mod:`bz2` default); ``zlib`` (level 9) and ``lz4`` (the ``lz4``
  package's frame format, LZ-SAC's compressor) as options.

The trajectories come from a run's ``eval_trajectories.npz`` (the final evaluation of training),
or from a fresh rollout of its ``model.pt`` (``rollout_episodes``; the paper uses 30).
"""

from __future__ import annotations

import bz2
import io
import os
import zlib
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import lz4.frame
import numpy as np

from terl_wrappers.analysis.runs import (
    POLICY_FILE,
    TRAJECTORIES_FILE,
    RunInfo,
    find_runs,
    read_trajectories,
    run_cells,
    run_fields,
    skipping_bad_runs,
    torch_threads,
)
from terl_wrappers.analysis.stats import CONFIDENCE, average_ci, mean_ci
from terl_wrappers.envs import make_env
from terl_wrappers.io import read_csv_rows, write_csv_rows
from terl_wrappers.rl import Policy, evaluate, load_policy
from terl_wrappers.spaces import ActionNormalizer

#: The paper's rounding (decimals) and compressor.
PAPER_DECIMALS = 1
PAPER_ALGORITHM = "bzip2"
#: The CSV's columns, in order.
COLUMNS: tuple[str, ...] = (
    "run",
    "task",
    "method",
    "seed",
    "episode",
    "length",
    "raw_bytes",
    "compressed_bytes",
    "algorithm",
    "decimals",
)


COMPRESSORS: dict[str, Callable[[bytes], bytes]] = {
    "bzip2": lambda data: bz2.compress(data, compresslevel=9),
    "zlib": lambda data: zlib.compress(data, level=9),
    "lz4": lz4.frame.compress,
}
"""Compressor name -> function."""


def available_algorithms() -> tuple[str, ...]:
    """The compressors, by name (``COMPRESSORS``' keys)."""
    return tuple(COMPRESSORS)


def _check_algorithm(algorithm: str) -> Callable[[bytes], bytes]:
    if algorithm not in COMPRESSORS:
        raise ValueError(f"unknown algorithm {algorithm!r}; choose from {', '.join(COMPRESSORS)}")
    return COMPRESSORS[algorithm]


def npy_bytes(trajectory: np.ndarray, decimals: int = PAPER_DECIMALS) -> bytes:
    """The ``.npy`` file of ``trajectory`` rounded to ``decimals``, as bytes (float64).

    Example:
        >>> len(npy_bytes(np.zeros((10, 3))))  # 128-byte header + 30 float64
        368
    """
    rounded = np.round(np.asarray(trajectory, dtype=np.float64), decimals)
    buffer = io.BytesIO()
    np.save(buffer, rounded, allow_pickle=False)
    return buffer.getvalue()


def compressed_size(
    trajectory: np.ndarray, algorithm: str = PAPER_ALGORITHM, decimals: int = PAPER_DECIMALS
) -> tuple[int, int]:
    """``(raw, compressed)`` size in bytes of a trajectory's rounded ``.npy``.

    Example:
        >>> t = np.arange(1000)[:, None] % 20 * np.ones((1, 6))  # periodic
        >>> noise = np.random.default_rng(0).normal(size=(1000, 6))
        >>> compressed_size(t)[1] < compressed_size(noise)[1]
        True
    """
    compress = _check_algorithm(algorithm)
    raw = npy_bytes(trajectory, decimals)
    return len(raw), len(compress(raw))


def trajectory_array(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """One state-action trajectory: ``[states | actions]``, shape ``(T, obs_dim + action_dim)``.

    Raises:
        ValueError: If the step counts differ.
    """
    states = np.asarray(states, dtype=np.float64).reshape(len(states), -1)
    actions = np.asarray(actions, dtype=np.float64).reshape(len(actions), -1)
    if len(states) != len(actions):
        raise ValueError(f"{len(states)} states but {len(actions)} actions")
    return np.concatenate([states, actions], axis=1)


def split_episodes(
    states: np.ndarray, actions: np.ndarray, lengths: np.ndarray
) -> list[np.ndarray]:
    """Cut concatenated evaluation episodes (as ``eval_trajectories.npz`` holds them) apart.

    Raises:
        ValueError: If the lengths do not add up to the number of steps.
    """
    lengths = np.asarray(lengths, dtype=np.int64).reshape(-1)
    if lengths.sum() != len(states) or len(states) != len(actions):
        raise ValueError(
            f"episode lengths sum to {lengths.sum()}, but there are {len(states)} states and "
            f"{len(actions)} actions"
        )
    bounds = np.cumsum(lengths)[:-1]
    return [
        trajectory_array(s, a)
        for s, a in zip(np.split(states, bounds), np.split(actions, bounds), strict=True)
    ]


@dataclass(frozen=True)
class CompressionResult:
    """One row of the compression CSV: one episode of one run."""

    run: str
    task: str
    method: str
    seed: int | None
    episode: int
    length: int
    raw_bytes: int
    compressed_bytes: int
    algorithm: str
    decimals: int

    def to_row(self) -> list[str]:
        return [
            *run_cells(self),
            str(self.episode),
            str(self.length),
            str(self.raw_bytes),
            str(self.compressed_bytes),
            self.algorithm,
            str(self.decimals),
        ]

    @classmethod
    def from_row(cls, row: dict[str, str]) -> CompressionResult:
        return cls(
            **run_fields(row),
            episode=int(row["episode"]),
            length=int(row["length"]),
            raw_bytes=int(row["raw_bytes"]),
            compressed_bytes=int(row["compressed_bytes"]),
            algorithm=row["algorithm"],
            decimals=int(row["decimals"]),
        )


def _rollout(
    policy: Policy,
    meta: Mapping[str, Any],
    episodes: int,
    seed: int,
    max_episode_steps: int | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    kwargs = {"max_episode_steps": max_episode_steps} if max_episode_steps else {}
    env = make_env(meta["env_id"], record_statistics=False, **kwargs)
    try:
        with torch_threads(1):
            result = evaluate(policy, env, ActionNormalizer(env.action_space), episodes, seed=seed)
    finally:
        env.close()
    return result.states, result.actions, result.lengths


def measure_compressibility(
    runs: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str] = "compression.csv",
    *,
    algorithm: str = PAPER_ALGORITHM,
    decimals: int = PAPER_DECIMALS,
    rollout_episodes: int | None = None,
    seed: int = 0,
    max_episode_steps: int | None = None,
    on_bad_run: Callable[[RunInfo, Exception], None] | None = None,
) -> Path:
    """Compress every episode of every run and write one CSV row per episode.

    Args:
        runs: Run folders, or folders above them.
        output: The CSV (overwritten, atomically).
        algorithm: ``"bzip2"`` (the paper), ``"zlib"`` or ``"lz4"``.
        decimals: Rounding before saving (the paper: 1).
        rollout_episodes: ``None`` reads each run's ``eval_trajectories.npz``; a number rolls
            the run's ``model.pt`` out for that many episodes instead (deterministic actions,
            reset seeds ``seed, seed + 1, ...``).
        seed: Reset seed of the first rolled-out episode.
        max_episode_steps: Override the task's episode length of rollouts.
        on_bad_run: Called with a run whose file (``eval_trajectories.npz``, or ``model.pt``
            for rollouts) cannot be loaded and the error; that run is then left out of the CSV
            and the others are measured. ``None``: the error is raised.

    Returns:
        The CSV's path.

    Raises:
        FileNotFoundError: If a path does not exist or holds no run with the needed file.
        ValueError: For an unknown algorithm or a bad count; a run's file that cannot be
            loaded, without ``on_bad_run``.
    """
    _check_algorithm(algorithm)
    if rollout_episodes is not None and rollout_episodes < 1:
        raise ValueError(f"rollout_episodes must be positive, got {rollout_episodes}")
    found = find_runs(runs, needs=TRAJECTORIES_FILE if rollout_episodes is None else POLICY_FILE)

    def load(run: RunInfo) -> Any:
        if rollout_episodes is None:
            return read_trajectories(run.trajectories_path)
        return load_policy(run.policy_path)

    rows: list[CompressionResult] = []
    for run, loaded in skipping_bad_runs(found, load, on_bad_run):
        if rollout_episodes is None:
            states, actions, lengths = loaded
        else:
            policy, meta = loaded
            states, actions, lengths = _rollout(
                policy, meta, rollout_episodes, seed, max_episode_steps
            )
        for episode, trajectory in enumerate(split_episodes(states, actions, lengths)):
            raw, compressed = compressed_size(trajectory, algorithm, decimals)
            rows.append(
                CompressionResult(
                    run=run.run,
                    task=run.task,
                    method=run.method,
                    seed=run.seed,
                    episode=episode,
                    length=len(trajectory),
                    raw_bytes=raw,
                    compressed_bytes=compressed,
                    algorithm=algorithm,
                    decimals=decimals,
                )
            )
    return write_csv_rows(output, COLUMNS, (r.to_row() for r in rows))


def read_compression(path: str | os.PathLike[str]) -> list[CompressionResult]:
    """Read a CSV written by :func:`measure_compressibility`.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If its header is not :data:`COLUMNS`.
    """
    rows = read_csv_rows(path, COLUMNS, "compression", written_by="terl compress")
    return [CompressionResult.from_row(row) for row in rows]


@dataclass(frozen=True)
class RunSize:
    """A run's mean compressed size over its episodes, raw and normalized."""

    run: str
    task: str
    method: str
    seed: int | None
    compressed_bytes: float
    raw_bytes: float
    normalized: float


def normalized_sizes(results: Sequence[CompressionResult]) -> list[RunSize]:
    """Each run's mean compressed size, and that size divided by its task's normalizer.

    The normalizer of a task is the largest, over methods, of the mean over the method's runs of
    their mean compressed size: the least compressible method scores 1.0.

    Raises:
        ValueError: If the rows mix compressors or roundings (their sizes do not compare).
    """
    settings = {(r.algorithm, r.decimals) for r in results}
    if len(settings) > 1:
        raise ValueError(f"the rows mix compressors/roundings {sorted(settings)}; compare one")
    per_run: dict[tuple[str, str, str, int | None], list[tuple[int, int]]] = defaultdict(list)
    for r in results:
        per_run[(r.task, r.method, r.run, r.seed)].append((r.compressed_bytes, r.raw_bytes))
    means = {k: np.mean(np.asarray(v, dtype=np.float64), axis=0) for k, v in per_run.items()}
    per_method: dict[tuple[str, str], list[float]] = defaultdict(list)
    for (task, method, _, _), (compressed, _) in means.items():
        per_method[(task, method)].append(float(compressed))
    normalizer: dict[str, float] = {}
    for (task, _), values in per_method.items():
        normalizer[task] = max(normalizer.get(task, 0.0), float(np.mean(values)))
    return [
        RunSize(run, task, method, seed, float(c), float(raw), float(c) / normalizer[task])
        for (task, method, run, seed), (c, raw) in sorted(means.items(), key=lambda kv: kv[0][:3])
    ]


def summarize_compression(
    results: Sequence[CompressionResult], confidence: float = CONFIDENCE
) -> dict[str, dict[str, tuple[float, float]]]:
    """Normalized size, mean and CI half-width: ``{task or "all": {method: (mean, ci)}}``.

    Per task the CI is over the method's runs (:func:`mean_ci`); ``"all"`` averages the task
    means with :func:`average_ci` (the paper's figure: the average over tasks).
    """
    sizes = normalized_sizes(results)
    groups: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for s in sizes:
        groups[s.method][s.task].append(s.normalized)
    summary: dict[str, dict[str, tuple[float, float]]] = defaultdict(dict)
    for method, per_task in groups.items():
        for task, values in per_task.items():
            summary[task][method] = mean_ci(values, confidence)
        summary["all"][method] = average_ci(list(per_task.values()), confidence)
    return dict(summary)
