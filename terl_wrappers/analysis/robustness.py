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
flushed and synced to disk; an interrupted evaluation loses at most the blocks it was running
(one per job). A rerun with the same output reads the CSV, drops a torn last line, skips every
block it asks for that already has its episodes, evaluates again a block with fewer episodes
than asked for (e.g. ``episodes`` raised from 5 to 30), and leaves blocks it does not ask for
alone. While an evaluation writes a CSV it holds ``<csv>.lock``: a second one started on the
same CSV is refused (:class:`EvaluationInUse`), since both would append the blocks missing.

Beside the CSV, ``<csv>.settings.json`` records what its numbers depend on beyond the block:
the evaluation settings (``seed``, ``max_episode_steps``, ``env_id``, ``deterministic``), the
definition of each perturbation evaluated (its wrapper and fixed arguments, e.g. the pushes'
probability) and a SHA-256 of each run's policy file. A rerun with other settings, or with a
perturbation defined otherwise, is refused (one CSV holds one protocol: write to another one);
a run whose policy file changed since its rows were written (trained again) loses its rows and
is evaluated again.

This module runs the evaluation. The grids and :func:`resolve_perturbations` live with the
perturbations' registry (:mod:`~terl_wrappers.analysis.perturbations`), the CSV's rows and its
resumable store in :mod:`~terl_wrappers.analysis.robustness_store`, the curves and tables of the
rows in :mod:`~terl_wrappers.analysis.robustness_aggregation`; their names are importable from
here too.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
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
    definitions,
    resolve_perturbations,
)
from terl_wrappers.analysis.perturbations import perturbation as _entry
from terl_wrappers.analysis.robustness_aggregation import (
    CurvePoint,
    block_of,
    evaluated_blocks,
    normalized_curves,
    performance_kept,
    perturbations_of,
    run_means,
    task_normalizers,
)
from terl_wrappers.analysis.robustness_store import (
    BASELINE,
    BASELINE_LEVEL,
    COLUMNS,
    EpisodeResult,
    EvaluationInUse,
    append_results,
    evaluation_lock,
    finished_blocks,
    level_key,
    policy_fingerprint,
    read_results,
    settings_path,
)
from terl_wrappers.analysis.runs import (
    POLICY_FILE,
    RunInfo,
    check_policy_fits,
    find_runs,
    skipping_bad_runs,
    task_name,
    torch_threads,
)
from terl_wrappers.envs import make_env
from terl_wrappers.rl import Policy, evaluate, load_policy
from terl_wrappers.spaces import ActionNormalizer

# The protocol's names in one place, wherever they live: the grids with the perturbations'
# registry, the CSV's rows with its store, the curves and tables with the aggregation.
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
    "EvaluationInUse",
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

#: Episodes per run and level in the paper.
PAPER_EPISODES = 30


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
    jobs: int = 1,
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
        jobs: Worker processes evaluating blocks at once (each with ``threads`` torch
            threads). The rows are the same for any number of jobs; with more than one, the
            blocks are written to the CSV in the order they finish.

    Returns:
        The CSV's path.

    Raises:
        FileNotFoundError: If a policy path does not exist or holds no ``model.pt``.
        ValueError: For bad perturbations or counts, duplicate run names, an existing CSV with
            other columns, or one with rows evaluated with other settings (see the module's
            docstring); a policy file that cannot be loaded, without ``on_bad_run``.
        EvaluationInUse: If another evaluation is writing ``output`` now.
    """
    grids = resolve_perturbations(perturbations, grid)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    if max_episode_steps is not None and max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be positive, got {max_episode_steps}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive int, got {jobs!r}")
    runs = find_runs(policies, needs=POLICY_FILE)
    path = Path(output)
    path.parent.mkdir(parents=True, exist_ok=True)
    blocks: list[tuple[str, float]] = [(BASELINE, BASELINE_LEVEL)] if baseline else []
    blocks += [(name, level) for name, levels in grids.items() for level in levels]
    wanted = {(run.run, name, level_key(level)) for run in runs for name, level in blocks}
    settings = {
        "seed": seed,
        "max_episode_steps": max_episode_steps,
        "env_id": env_id,
        "deterministic": deterministic,
    }
    policies = {run.run: policy_fingerprint(run.policy_path) for run in runs}
    # One evaluation writes a CSV at a time: two would append the same blocks.
    with evaluation_lock(path):
        finished = finished_blocks(path, wanted, episodes, settings, policies, definitions(grids))
        todo = {
            run.run: [b for b in blocks if (run.run, b[0], level_key(b[1])) not in finished]
            for run in runs
        }
        total = episodes * sum(len(v) for v in todo.values())
        with (
            torch_threads(threads),
            tqdm(total=total, disable=not progress, desc="robustness", unit="ep") as bar,
        ):

            def skip(run: RunInfo, err: Exception) -> None:
                assert on_bad_run is not None  # skip is passed only with it
                bar.total -= episodes * len(todo[run.run])  # the run's episodes will not come
                bar.refresh()
                on_bad_run(run, err)

            pending = [run for run in runs if todo[run.run]]
            loaded = skipping_bad_runs(
                pending,
                lambda run: load_policy(run.policy_path),
                None if on_bad_run is None else skip,
            )
            protocol = _Protocol(episodes, seed, max_episode_steps, env_id, deterministic)
            if jobs == 1:
                for run, (policy, meta) in loaded:
                    _evaluate_run(run, policy, meta, todo[run.run], protocol, path, bar)
            else:
                blocks_todo = [(run, block) for run, _ in loaded for block in todo[run.run]]
                if blocks_todo:
                    _evaluate_in_parallel(blocks_todo, protocol, path, bar, jobs, threads)
    return path


@dataclass(frozen=True)
class _Protocol:
    """The settings every block of one evaluation shares."""

    episodes: int
    seed: int
    max_episode_steps: int | None
    env_id: str | None
    deterministic: bool

    def make_env(self, meta: Mapping[str, Any]) -> tuple[str, gym.Env[Any, Any]]:
        """The policy's task id (or the override) and a fresh env of it."""
        task_id = self.env_id or meta["env_id"]
        kwargs = {"max_episode_steps": self.max_episode_steps} if self.max_episode_steps else {}
        return task_id, make_env(task_id, record_statistics=False, **kwargs)


def _evaluate_run(
    run: RunInfo,
    policy: Policy,
    meta: Mapping[str, Any],
    blocks: Sequence[tuple[str, float]],
    protocol: _Protocol,
    path: Path,
    bar: tqdm,
) -> None:
    """Evaluate one run's blocks on one env, appending each block's rows as it finishes."""
    task_id, env = protocol.make_env(meta)
    try:
        check_policy_fits(
            policy, env, policy_path=run.policy_path, env_id=task_id, trained_on=meta["env_id"]
        )
        for perturbation, level in blocks:
            bar.set_postfix_str(f"{run.run} {perturbation}={level:g}", refresh=False)
            rows = _evaluate_block(
                run, policy, env, perturbation, level, protocol, lambda: bar.update(1)
            )
            append_results(path, rows)
    finally:
        env.close()


def _evaluate_block(
    run: RunInfo,
    policy: Policy,
    env: gym.Env[Any, Any],
    perturbation: str,
    level: float,
    protocol: _Protocol,
    on_episode: Callable[[], None] = lambda: None,
) -> list[EpisodeResult]:
    """The rows of one (run, perturbation, level) block: ``protocol.episodes`` episodes."""
    task = run.task if protocol.env_id is None else task_name(protocol.env_id)
    action_normalizer = ActionNormalizer(env.action_space)
    rows = []
    with perturbed(env, perturbation, level, protocol.seed) as penv:
        for episode in range(protocol.episodes):
            result = evaluate(
                policy,
                penv,
                action_normalizer,
                1,
                seed=protocol.seed + episode,
                deterministic=protocol.deterministic,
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
            on_episode()
    return rows


def _evaluate_in_parallel(
    blocks: Sequence[tuple[RunInfo, tuple[str, float]]],
    protocol: _Protocol,
    path: Path,
    bar: tqdm,
    jobs: int,
    threads: int | None,
) -> None:
    """Evaluate ``blocks`` in ``jobs`` worker processes, appending each block as it comes back.

    Every block is reset and seeded on its own (see the module's docstring), so a block's rows
    do not depend on which worker ran it or what ran before; only the order of the blocks in
    the CSV follows the order they finish in.
    """
    # spawn: a fresh interpreter per worker, so no torch or MuJoCo state is inherited by fork.
    context = multiprocessing.get_context("spawn")
    pool = context.Pool(min(jobs, len(blocks)), _init_worker, (protocol, threads))
    try:
        for run, perturbation, level, rows in pool.imap_unordered(_worker_block, blocks):
            bar.set_postfix_str(f"{run} {perturbation}={level:g}", refresh=False)
            append_results(path, rows)
            bar.update(len(rows))
        pool.close()
    finally:
        # On an error or Ctrl-C the blocks in flight are dropped: their rows were not written.
        pool.terminate()
        pool.join()


# One worker process's protocol, and the policies and envs it has loaded (by policy file and
# task id), reused across the blocks it is given.
_worker: dict[str, Any] = {}


def _init_worker(protocol: _Protocol, threads: int | None) -> None:
    # Ctrl-C is the parent's to handle: it terminates the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if threads is not None:
        torch.set_num_threads(threads)
    _worker.update(protocol=protocol, policies={}, envs={})


def _worker_block(
    job: tuple[RunInfo, tuple[str, float]],
) -> tuple[str, str, float, list[EpisodeResult]]:
    run, (perturbation, level) = job
    protocol: _Protocol = _worker["protocol"]
    policies: dict[Path, tuple[Policy, Mapping[str, Any]]] = _worker["policies"]
    envs: dict[str, gym.Env[Any, Any]] = _worker["envs"]
    if run.policy_path not in policies:
        policies[run.policy_path] = load_policy(run.policy_path)
    policy, meta = policies[run.policy_path]
    task_id = protocol.env_id or meta["env_id"]
    if task_id not in envs:
        envs[task_id] = protocol.make_env(meta)[1]
    env = envs[task_id]
    check_policy_fits(
        policy, env, policy_path=run.policy_path, env_id=task_id, trained_on=meta["env_id"]
    )
    rows = _evaluate_block(run, policy, env, perturbation, level, protocol)
    return run.run, perturbation, level, rows
