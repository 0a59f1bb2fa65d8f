"""Zero-shot robustness of trained policies: the paper's perturbation grids, written to a tidy CSV.

Each trained policy is evaluated without perturbation (the baseline) and under every level of
every perturbation, ``episodes`` episodes each (the paper: 30), with its deterministic (mean)
action. One CSV row per episode:

    run,task,method,seed,perturbation,level,episode,return,length

``perturbation`` is ``none`` (baseline, ``level`` 0.0) or a name of
:data:`~terl_wrappers.analysis.perturbations.PERTURBATIONS`: the paper's ``mass`` (``level`` =
mass scale), ``action_noise`` and ``obs_noise`` (``level`` = sigma), and ``friction``,
``actuator_strength``, ``gravity_scale`` (scales), ``push`` (force relative to the robot's
weight), ``delay`` (control steps), ``dropped_actions``, ``stuck_actions`` and ``dropped_obs``
(probabilities). The plots and tables place the baseline at each perturbation's identity level
(a scale of 1.0, else 0.0). Levels come from a named grid (:data:`GRIDS`: ``paper``, the
default, or ``stress``) or are given per perturbation.

Episode ``i`` of every block is reset with seed ``seed + i``, for every run, perturbation and
level alike (common random numbers: differences between levels are not reset luck), and the
random wrappers (noises, pushes, drops, sticks) are seeded by that reset seed, so every episode
is reproducible on its own.

Resuming: each finished (run, perturbation, level) block is appended to the CSV in one write,
flushed and synced to disk; an interrupted evaluation loses at most the block it was running. A
rerun with the same output reads the CSV, drops a torn last line, skips every block it asks for
that already has its episodes, evaluates again a block with fewer episodes than asked for (e.g.
``episodes`` raised from 5 to 30), and leaves blocks it does not ask for alone.

Beside the CSV, ``<csv>.settings.json`` records what its numbers depend on beyond the block:
the evaluation settings (``seed``, ``max_episode_steps``, ``env_id``, ``deterministic``), the
definition of each perturbation evaluated (its wrapper and fixed arguments, e.g. the pushes'
probability) and a SHA-256 of each run's policy file. A rerun with other settings, or with a
perturbation defined otherwise, is refused (one CSV holds one protocol: write to another one);
a run whose policy file changed since its rows were written (trained again) loses its rows and
is evaluated again.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import warnings
from collections import defaultdict
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from terl_wrappers.analysis.perturbations import (
    ACTION_NOISE_SIGMAS,
    GRIDS,
    IDENTITY_LEVELS,
    MASS_SCALES,
    OBSERVATION_NOISE_SIGMAS,
    PAPER_GRIDS,
    PERTURBATIONS,
    STRESS_GRIDS,
    check_grid,
    definitions,
    grid_levels,
    identity_level,
    ordered,
)
from terl_wrappers.analysis.perturbations import perturbation as _entry
from terl_wrappers.analysis.runs import (
    POLICY_FILE,
    RunInfo,
    check_policy_fits,
    find_runs,
    task_name,
    torch_threads,
)
from terl_wrappers.analysis.stats import CONFIDENCE, average_ci
from terl_wrappers.envs import make_env
from terl_wrappers.io import atomic_write_text
from terl_wrappers.rl import Policy, evaluate, load_policy
from terl_wrappers.spaces import ActionNormalizer

__all__ = [
    "ACTION_NOISE_SIGMAS",
    "BASELINE",
    "BASELINE_LEVEL",
    "COLUMNS",
    "GRIDS",
    "IDENTITY_LEVELS",
    "MASS_SCALES",
    "OBSERVATION_NOISE_SIGMAS",
    "PAPER_EPISODES",
    "PAPER_GRIDS",
    "PERTURBATIONS",
    "STRESS_GRIDS",
    "CurvePoint",
    "EpisodeResult",
    "block_of",
    "evaluate_robustness",
    "evaluated_blocks",
    "normalized_curves",
    "performance_kept",
    "perturbations_of",
    "perturbed",
    "read_results",
    "resolve_perturbations",
    "run_means",
    "settings_path",
    "task_normalizers",
]

#: ``perturbation`` and ``level`` of the unperturbed rows.
BASELINE = "none"
BASELINE_LEVEL = 0.0
#: Episodes per run and level in the paper.
PAPER_EPISODES = 30
#: The CSV's columns, in order.
COLUMNS: tuple[str, ...] = (
    "run",
    "task",
    "method",
    "seed",
    "perturbation",
    "level",
    "episode",
    "return",
    "length",
)


@dataclass(frozen=True)
class EpisodeResult:
    """One row of the robustness CSV."""

    run: str
    task: str
    method: str
    seed: int | None
    perturbation: str
    level: float
    episode: int
    episode_return: float
    length: int

    def to_row(self) -> list[str]:
        return [
            self.run,
            self.task,
            self.method,
            "" if self.seed is None else str(self.seed),
            self.perturbation,
            repr(float(self.level)),
            str(self.episode),
            repr(float(self.episode_return)),
            str(self.length),
        ]

    @classmethod
    def from_row(cls, row: Mapping[str, str]) -> EpisodeResult:
        return cls(
            run=row["run"],
            task=row["task"],
            method=row["method"],
            seed=int(row["seed"]) if row["seed"] else None,
            perturbation=row["perturbation"],
            level=float(row["level"]),
            episode=int(row["episode"]),
            episode_return=float(row["return"]),
            length=int(row["length"]),
        )


def _level_key(level: float) -> float:
    return round(float(level), 12)


def _block_key(r: EpisodeResult) -> tuple[str, str, float]:
    return r.run, r.perturbation, _level_key(r.level)


# ------------------------------------------------------------------------------ perturbations
def resolve_perturbations(
    perturbations: Mapping[str, Sequence[float]] | Sequence[str] | None,
    grid: str = "paper",
) -> dict[str, tuple[float, ...]]:
    """Perturbation name -> levels: ``None`` for the grid, names for their levels in the grid.

    Args:
        perturbations: ``None``: every perturbation of ``grid``; names (``["mass", "push"]``):
            those, at their levels in ``grid``; ``{name: levels}``: those levels (``grid`` is
            not used).
        grid: ``"paper"`` (the paper's three perturbations and levels) or ``"stress"`` (easy,
            medium and hard levels of every perturbation), see :data:`GRIDS`.

    Example:
        >>> resolve_perturbations(["delay"], grid="stress")
        {'delay': (1.0, 2.0, 3.0)}

    Raises:
        ValueError: For an unknown name or grid, a name the grid has no levels for, an empty
            grid, or a level out of the perturbation's range (mass scale finite and > 0, sigma
            finite and >= 0, probability in [0, 1], delay a whole number >= 0, ...).
    """
    levels = grid_levels(grid)
    if perturbations is None:
        return levels
    if isinstance(perturbations, str):
        perturbations = [perturbations]
    if not isinstance(perturbations, Mapping):
        for name in perturbations:
            _entry(name)  # unknown names first: their message lists the known ones
            if name not in levels:
                raise ValueError(
                    f"perturbation {name!r} has no levels in the {grid} grid: give its levels "
                    f"({{{name!r}: [...]}}, terl evaluate --levels {name}=...), or choose "
                    f"another grid ({', '.join(g for g in GRIDS if name in GRIDS[g])})"
                )
        perturbations = {name: levels[name] for name in perturbations}
    return check_grid(perturbations)


@contextmanager
def perturbed(
    env: gym.Env[Any, Any], perturbation: str, level: float, seed: int | None = None
) -> Iterator[gym.Env[Any, Any]]:
    """``env`` under one perturbation; the inner env is left as it was on exit (physics restored).

    Args:
        env: The environment (as :func:`~terl_wrappers.make_env` makes it).
        perturbation: ``"none"`` or a name of
            :data:`~terl_wrappers.analysis.perturbations.PERTURBATIONS`.
        level: The perturbation's level (ignored for ``"none"``).
        seed: Seeds a random wrapper's generator until ``reset(seed=...)`` reseeds it (every
            episode of an evaluation is reset with its own seed).

    Raises:
        ValueError: For an unknown perturbation or a level out of its range.
    """
    if perturbation == BASELINE:
        yield env
        return
    wrapped = _entry(perturbation).wrap(env, level, seed)
    try:
        yield wrapped
    finally:
        # The physics wrappers change the shared MuJoCo model: write its nominal values back,
        # without closing the inner env, which the next block uses.
        restore = getattr(wrapped, "restore", None)
        if restore is not None:
            restore()


# -------------------------------------------------------------------------------------- CSV I/O
def read_results(path: str | os.PathLike[str]) -> list[EpisodeResult]:
    """Read a robustness CSV written by :func:`evaluate_robustness`.

    A torn last line (an evaluation interrupted, or still writing) is left out with a warning.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If its header is not :data:`COLUMNS`.
    """
    rows, torn = _read(Path(path))
    if torn:
        warnings.warn(f"{path}: incomplete last line left out", stacklevel=2)
    return rows


def _read(path: Path) -> tuple[list[EpisodeResult], bool]:
    """Rows of the CSV and whether it ended in a torn line (which is left out)."""
    if not path.is_file():
        raise FileNotFoundError(f"robustness results not found: {path} is not a file")
    text = path.read_text()
    torn = False
    if text and not text.endswith("\n"):  # an interrupted write: drop the partial last line
        text, torn = text[: text.rfind("\n") + 1], True
    reader = csv.DictReader(io.StringIO(text))
    if tuple(reader.fieldnames or ()) != COLUMNS:
        raise ValueError(
            f"{path} is not a robustness CSV: its columns are {reader.fieldnames}, expected "
            f"{list(COLUMNS)}"
        )
    return [EpisodeResult.from_row(row) for row in reader], torn


def _write_all(path: Path, rows: Sequence[EpisodeResult]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(COLUMNS)
    writer.writerows(r.to_row() for r in rows)
    atomic_write_text(path, buffer.getvalue())


def _append(path: Path, rows: Sequence[EpisodeResult]) -> None:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(r.to_row() for r in rows)
    with path.open("a") as f:
        f.write(buffer.getvalue())
        f.flush()
        os.fsync(f.fileno())


def settings_path(path: str | os.PathLike[str]) -> Path:
    """The record of a robustness CSV's settings and policies: ``<csv>.settings.json``."""
    path = Path(path)
    return path.with_name(path.name + ".settings.json")


def _fingerprint(policy: Path) -> str:
    """SHA-256 of a policy file: a run trained again has another one."""
    digest = hashlib.sha256()
    with policy.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _read_record(path: Path, csv_path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ValueError(
            f"{csv_path} holds results, but not the record of the settings they were evaluated "
            f"with ({path} is missing; an older terl wrote the CSV, or the record was deleted): "
            "write to another CSV, or delete this one to evaluate again"
        )
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not a robustness settings record: {err}") from err
    if not isinstance(record, dict) or record.get("version") != 1:
        raise ValueError(f"{path} is not a robustness settings record (version 1)")
    return record


def _check_settings(csv_path: Path, recorded: Mapping[str, Any], now: Mapping[str, Any]) -> None:
    """Refuse to add episodes evaluated with other settings than the CSV's to it."""
    differ = [
        f"{name} {recorded.get(name)!r} (now {value!r})"
        for name, value in now.items()
        if recorded.get(name) != value
    ]
    if differ:
        raise ValueError(
            f"{csv_path} holds episodes evaluated with other settings: "
            + ", ".join(differ)
            + "; its rows would mix with the new ones. Write to another CSV, or delete it (and "
            f"{settings_path(csv_path).name}) to evaluate again"
        )


def _check_definitions(
    csv_path: Path, recorded: Mapping[str, str], now: Mapping[str, str], rows: Sequence[Any]
) -> None:
    """Refuse to add episodes of a perturbation defined otherwise than the CSV's rows of it."""
    present = {r.perturbation for r in rows}
    differ = [
        f"{name} was {recorded[name]} (now {definition})"
        for name, definition in now.items()
        if name in present and name in recorded and recorded[name] != definition
    ]
    if differ:
        raise ValueError(
            f"{csv_path} holds episodes of perturbations defined otherwise: "
            + "; ".join(differ)
            + ". Write to another CSV, or delete it (and "
            f"{settings_path(csv_path).name}) to evaluate again"
        )


def _finished_blocks(
    path: Path,
    wanted: set[tuple[str, str, float]],
    episodes: int,
    settings: Mapping[str, Any],
    policies: Mapping[str, str],
    perturbations: Mapping[str, str] | None = None,
) -> set[tuple[str, str, float]]:
    """The wanted blocks already complete in ``path``, evaluated with ``settings``.

    Rewrites the file without a torn last line, without the rows of wanted blocks that have
    fewer than ``episodes`` episodes and without the rows of runs whose policy file is not the
    one they were evaluated with (``policies``: run -> fingerprint); they are evaluated again.
    Other blocks are kept as they are. Then records the settings, the definitions of the
    ``perturbations`` (name -> definition) and the fingerprints.

    Raises:
        ValueError: If the CSV has rows evaluated with other settings, or no record of them,
            or rows of a perturbation whose recorded definition is not the one given.
    """
    record_path = settings_path(path)
    rows: list[EpisodeResult] = []
    torn = False
    known: dict[str, str] = {}
    defined: dict[str, str] = {}
    perturbations = dict(perturbations or {})
    if path.exists() and path.stat().st_size > 0:
        rows, torn = _read(path)
    if rows:
        record = _read_record(record_path, path)
        _check_settings(path, record["settings"], settings)
        # Records written before perturbations were recorded hold only the paper's three,
        # whose definitions never changed.
        defined = dict(record.get("perturbations", {}))
        _check_definitions(path, defined, perturbations, rows)
        known = dict(record["policies"])
    changed = sorted(
        {r.run for r in rows if r.run in policies and known.get(r.run) != policies[r.run]}
    )
    if changed:
        warnings.warn(
            f"{path}: the policy file of {', '.join(changed)} changed since its rows were "
            "written; evaluating again",
            stacklevel=3,
        )
    episodes_of: dict[tuple[str, str, float], set[int]] = defaultdict(set)
    for r in rows:
        if r.run not in changed:
            episodes_of[_block_key(r)].add(r.episode)
    needed = set(range(episodes))
    finished = {key for key in wanted if needed <= episodes_of.get(key, set())}
    stale = {key for key in wanted if key in episodes_of and key not in finished}
    if not rows or torn or stale or changed:
        _write_all(path, [r for r in rows if r.run not in changed and _block_key(r) not in stale])
    # After the rows: a crash in between leaves old fingerprints, and the runs evaluated again.
    record = {
        "version": 1,
        "settings": dict(settings),
        "perturbations": {**defined, **perturbations},
        "policies": {**known, **policies},
    }
    atomic_write_text(record_path, json.dumps(record, indent=1, sort_keys=True) + "\n")
    return finished


# ----------------------------------------------------------------------------------- evaluation
def evaluate_robustness(
    policies: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    perturbations: Mapping[str, Sequence[float]] | Sequence[str] | None = None,
    episodes: int = PAPER_EPISODES,
    output: str | os.PathLike[str] = "robustness.csv",
    *,
    seed: int = 0,
    max_episode_steps: int | None = None,
    env_id: str | None = None,
    baseline: bool = True,
    deterministic: bool = True,
    progress: bool = True,
    threads: int | None = 1,
    on_bad_run: Callable[[RunInfo, Exception], None] | None = None,
    grid: str = "paper",
) -> Path:
    """Evaluate trained policies under perturbations, appending one CSV row per episode.

    Args:
        policies: Run folders, ``model.pt`` files, or folders above run folders (searched for
            ``model.pt``). Each run's task and method come from its ``summary.json`` or
            ``model.pt``; its name (the folder's) must be unique.
        perturbations: ``None`` for every perturbation of ``grid`` at its levels; names
            (``["mass", "obs_noise"]``) for their levels in ``grid``; or ``{name: levels}``
            (see :func:`resolve_perturbations`).
        episodes: Episodes per run and level (the paper: 30).
        output: The CSV; if it exists, its complete blocks are kept and skipped.
        seed: Reset seed of episode 0 of every block (episode ``i``: ``seed + i``).
        max_episode_steps: Override the task's episode length (for quick checks).
        env_id: Evaluate on this task instead of the one each policy was trained on.
        baseline: Also evaluate without perturbation (``perturbation="none"``); the tables and
            normalized plots need it.
        deterministic: Act with the mean action (the paper's evaluation) instead of sampling.
        progress: Show a progress bar (episodes).
        threads: Torch CPU threads while evaluating, restored after; one is fastest for
            inference on one observation at a time (see
            :func:`~terl_wrappers.analysis.runs.torch_threads`). ``None`` keeps torch's setting.
        on_bad_run: Called with a run whose policy file cannot be loaded (corrupt, empty,
            truncated, foreign) and the error; that run is then skipped and the others are
            evaluated. ``None``: the error is raised.
        grid: The named grid of the levels (:data:`GRIDS`): ``"paper"`` (the paper's mass,
            action noise and observation noise levels) or ``"stress"`` (every perturbation at
            an easy, a medium and a hard level).

    Returns:
        The CSV's path.

    Raises:
        FileNotFoundError: If a policy path does not exist or holds no ``model.pt``.
        ValueError: For bad perturbations or counts, duplicate run names, an existing CSV with
            other columns, or one with rows evaluated with other settings (see the module's
            docstring); a policy file that cannot be loaded, without ``on_bad_run``.
    """
    grids = resolve_perturbations(perturbations, grid)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    if max_episode_steps is not None and max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be positive, got {max_episode_steps}")
    runs = find_runs(policies, needs=POLICY_FILE)
    path = Path(output)
    path.parent.mkdir(parents=True, exist_ok=True)
    blocks: list[tuple[str, float]] = [(BASELINE, BASELINE_LEVEL)] if baseline else []
    blocks += [(name, level) for name, levels in grids.items() for level in levels]
    wanted = {(run.run, name, _level_key(level)) for run in runs for name, level in blocks}
    settings = {
        "seed": seed,
        "max_episode_steps": max_episode_steps,
        "env_id": env_id,
        "deterministic": deterministic,
    }
    policies = {run.run: _fingerprint(run.policy_path) for run in runs}
    finished = _finished_blocks(path, wanted, episodes, settings, policies, definitions(grids))
    todo = {
        run.run: [b for b in blocks if (run.run, b[0], _level_key(b[1])) not in finished]
        for run in runs
    }
    total = episodes * sum(len(v) for v in todo.values())
    with (
        torch_threads(threads),
        tqdm(total=total, disable=not progress, desc="robustness", unit="ep") as bar,
    ):
        for run in runs:
            if not todo[run.run]:
                continue
            try:
                policy, meta = load_policy(run.policy_path)
            except Exception as err:  # whatever is wrong with the file, the run cannot be done
                if on_bad_run is None:
                    raise
                bar.total -= episodes * len(todo[run.run])
                bar.refresh()
                on_bad_run(run, err)
                continue
            _evaluate_run(
                run,
                policy,
                meta,
                todo[run.run],
                episodes=episodes,
                path=path,
                seed=seed,
                max_episode_steps=max_episode_steps,
                env_id=env_id,
                deterministic=deterministic,
                bar=bar,
            )
    return path


def _evaluate_run(
    run: RunInfo,
    policy: Policy,
    meta: Mapping[str, Any],
    blocks: Sequence[tuple[str, float]],
    *,
    episodes: int,
    path: Path,
    seed: int,
    max_episode_steps: int | None,
    env_id: str | None,
    deterministic: bool,
    bar: tqdm,
) -> None:
    task_id = env_id or meta["env_id"]
    task = run.task if env_id is None else task_name(env_id)
    kwargs = {"max_episode_steps": max_episode_steps} if max_episode_steps else {}
    env = make_env(task_id, record_statistics=False, **kwargs)
    scaler = ActionNormalizer(env.action_space)
    try:
        check_policy_fits(
            policy, env, policy_path=run.policy_path, env_id=task_id, trained_on=meta["env_id"]
        )
        for perturbation, level in blocks:
            bar.set_postfix_str(f"{run.run} {perturbation}={level:g}", refresh=False)
            rows = []
            with perturbed(env, perturbation, level, seed) as penv:
                for episode in range(episodes):
                    result = evaluate(
                        policy, penv, scaler, 1, seed=seed + episode, deterministic=deterministic
                    )
                    rows.append(
                        EpisodeResult(
                            run=run.run,
                            task=task,
                            method=run.method,
                            seed=run.seed,
                            perturbation=perturbation,
                            level=float(level),
                            episode=episode,
                            episode_return=float(result.returns[0]),
                            length=int(result.lengths[0]),
                        )
                    )
                    bar.update(1)
            _append(path, rows)
    finally:
        env.close()


# ---------------------------------------------------------------------------------- aggregation
def run_means(results: Sequence[EpisodeResult]) -> dict[tuple[str, str, str, str, float], float]:
    """Mean return per ``(task, method, run, perturbation, level)`` over its episodes."""
    groups: dict[tuple[str, str, str, str, float], list[float]] = defaultdict(list)
    for r in results:
        key = (r.task, r.method, r.run, r.perturbation, _level_key(r.level))
        groups[key].append(r.episode_return)
    return {key: float(np.mean(v)) for key, v in groups.items()}


def block_of(result: EpisodeResult) -> tuple[str, float]:
    """The ``(perturbation, level)`` block of a row, its level rounded as blocks are keyed."""
    return result.perturbation, _level_key(result.level)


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
    tasks of the mean over its runs, with the confidence interval of :func:`average_ci`. The
    point at the identity level (a scale of 1.0, else 0.0: :data:`IDENTITY_LEVELS`) is the
    baseline. A method is averaged over
    the tasks it has results for at that level (``tasks`` says how many).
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
