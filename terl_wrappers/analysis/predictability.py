"""Bits per step of trained policies' actions: under their own predictor and a shared one.

TERL's training signal is ``-log2 q(a_t | z_t, z_{t+1}, a_{t-1})``, the bits per step an action
costs under the run's learned predictor. That number is the run's own yardstick: a TERL run's
predictor was trained on that run's actions, and SAC runs have none. To compare methods, every
run of a task is also scored by **one shared predictor**: a fresh
:class:`~terl_wrappers.TrajectoryEntropyModel` (the paper's shape) trained by maximum likelihood
on the first half of every run's evaluation episodes, pooled, and scored on the held-out second
half of each run's episodes. Fewer bits under the shared predictor means actions that are easier
to predict from the state trajectory, for everyone's same model.

Bits of continuous actions are differential (a density, not a probability): they can be
negative, and only differences between runs under the same predictor mean something.
"""

from __future__ import annotations

import csv
import functools
import io
import math
import os
import warnings
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from terl_wrappers.analysis.runs import (
    TRAJECTORIES_FILE,
    RunInfo,
    find_runs,
    method_label,
    order_methods,
    order_tasks,
    read_trajectories,
    run_fields,
    task_label,
    torch_threads,
)
from terl_wrappers.analysis.stats import mean_ci
from terl_wrappers.entropy_model import (
    LOG_2,
    EntropyModelConfig,
    TrajectoryEntropyModel,
    trajectory_log_q,
)
from terl_wrappers.envs import make_env
from terl_wrappers.io import atomic_write_text, load_torch_file, read_csv_rows, unreadable
from terl_wrappers.spaces import ActionNormalizer

#: The CSV's columns, in order.
COLUMNS: tuple[str, ...] = ("run", "task", "method", "seed", "own_bits", "shared_bits", "steps")


@dataclass(frozen=True)
class RunBits:
    """Bits per step of one run's held-out evaluation actions.

    Attributes:
        run: The run's name.
        task: Short task name.
        method: The method.
        seed: The training seed (``None`` if unknown).
        own_bits: Under the run's own learned predictor (TERL runs), else NaN.
        shared_bits: Under the task's shared predictor.
        steps: Scored steps (transitions of the held-out episodes).
    """

    run: str
    task: str
    method: str
    seed: int | None
    own_bits: float
    shared_bits: float
    steps: int


@dataclass(frozen=True)
class Episodes:
    """Recorded episodes, concatenated.

    Attributes:
        states: Flat states the actions were chosen on, ``(N, obs_dim)`` float32.
        actions: The actions, normalized onto ``[-1, 1]``, ``(N, action_dim)`` float32.
        lengths: Steps per episode, summing to ``N``.
    """

    states: np.ndarray
    actions: np.ndarray
    lengths: np.ndarray

    def split(self) -> tuple[Episodes, Episodes]:
        """First half of the episodes (at least one), and the rest."""
        if len(self.lengths) < 2:
            raise ValueError(
                "a run needs at least 2 evaluation episodes: one to train, one to score"
            )
        half = len(self.lengths) // 2
        cut = int(self.lengths[:half].sum())
        return (
            Episodes(self.states[:cut], self.actions[:cut], self.lengths[:half]),
            Episodes(self.states[cut:], self.actions[cut:], self.lengths[half:]),
        )

    def transitions(self) -> tuple[np.ndarray, ...]:
        """``(s_t, a_t, s_{t+1}, a_{t-1})`` rows of every step with a next state."""
        parts: list[list[np.ndarray]] = [[], [], [], []]
        start = 0
        for length in self.lengths:
            s = self.states[start : start + length]
            a = self.actions[start : start + length]
            prev = np.concatenate([np.zeros_like(a[:1]), a[:-1]])
            for out, part in zip(parts, (s[:-1], a[:-1], s[1:], prev[:-1]), strict=True):
                out.append(part)
            start += length
        return tuple(np.concatenate(p).astype(np.float32) for p in parts)


class NonFiniteDataError(ValueError):
    """A run's evaluation trajectories hold NaN or infinite numbers (the message says where)."""


@functools.cache
def _task_spaces(env_id: str) -> tuple[int, ActionNormalizer]:
    """A task's flat observation size and action bounds: one env made per task, not per run."""
    env = make_env(env_id)
    try:
        return gym.spaces.flatdim(env.observation_space), ActionNormalizer(env.action_space)
    finally:
        env.close()


def _non_finite(name: str, values: np.ndarray, lengths: np.ndarray) -> str | None:
    """Where ``values`` (one row per step) are NaN or infinite, in words; ``None`` if nowhere."""
    bad = ~np.isfinite(values)
    if not bad.any():
        return None
    steps = np.flatnonzero(bad.reshape(len(values), -1).any(axis=1))
    first = int(steps[0])
    episode = int(np.searchsorted(np.cumsum(lengths), first, side="right"))
    nan, inf = int(np.isnan(values).sum()), int(np.isinf(values).sum())
    return (
        f"{name} hold {nan} NaN and {inf} infinite value(s) in {len(steps)} step(s), the first "
        f"at step {first} (episode {episode})"
    )


def _read_episodes(run: RunInfo) -> Episodes:
    """A run's evaluation episodes, checked against its task and for non-finite numbers.

    Raises:
        UnreadableFileError: If the file cannot be read or its arrays do not fit together.
        NonFiniteDataError: If the states or actions hold NaN or infinite numbers.
        ValueError: If the run's task is unknown, or the arrays' sizes are not its task's.
    """
    path = run.trajectories_path
    states, actions, lengths = read_trajectories(path)
    lengths = np.asarray(lengths).reshape(-1)
    if states.ndim != 2 or actions.ndim != 2 or not np.issubdtype(lengths.dtype, np.integer):
        raise unreadable(
            path,
            "evaluation trajectories",
            f"states {states.shape}, actions {actions.shape} and lengths {lengths.dtype} are not "
            "(steps, obs_dim), (steps, action_dim) and integers, as training writes them",
        )
    if int(lengths.sum()) != len(states) or len(states) != len(actions) or (lengths < 0).any():
        raise unreadable(
            path,
            "evaluation trajectories",
            f"its episode lengths sum to {int(lengths.sum())}, but it holds {len(states)} states "
            f"and {len(actions)} actions",
        )
    if not run.env_id:
        raise ValueError(
            f"{run.folder}: the run's task id is unknown (its summary.json, with env_id, is "
            "missing): copy the summary.json that training wrote back into the folder"
        )
    obs_dim, action_normalizer = _task_spaces(run.env_id)
    action_dim = action_normalizer.dim
    if states.shape[1] != obs_dim or actions.shape[1] != action_dim:
        raise ValueError(
            f"evaluation trajectories {path} hold states of {states.shape[1]} and actions of "
            f"{actions.shape[1]} numbers, but the run's task {run.env_id} has {obs_dim} and "
            f"{action_dim}: the file is of another task, or the run's summary.json names the "
            "wrong env_id; put the run's own eval_trajectories.npz there, or fix its env_id"
        )
    found = [_non_finite("states", states, lengths), _non_finite("actions", actions, lengths)]
    problems = [text for text in found if text is not None]
    if problems:
        raise NonFiniteDataError(
            f"evaluation trajectories {path}: {'; '.join(problems)} (the policy or the "
            "simulation diverged, or the file was damaged), so no predictor can score them"
        )
    normalized = np.stack([action_normalizer.to_normalized(a) for a in actions]).astype(np.float32)
    return Episodes(states.astype(np.float32), normalized, lengths.astype(np.int64))


#: A run's file of the reward wrapper's final model (``TrajectoryEntropyWrapper.save``), which
#: examples/sb3_study.py writes beside a policy that does not use the encoder itself.
WRAPPER_MODEL_FILE = "terl_model.pt"


def _wrapper_model(path: Path) -> TrajectoryEntropyModel:
    """The entropy model of a wrapper's saved file (``TrajectoryEntropyWrapper.save``)."""
    from terl_wrappers.online_trainer import CHECKPOINT_FORMAT

    state = load_torch_file(path, what="TERL wrapper model")
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(
            f"{path} is not a TERL wrapper's model file (TrajectoryEntropyWrapper.save): "
            "remove it, or put the file the run's wrapper saved there"
        )
    try:
        model = TrajectoryEntropyModel(EntropyModelConfig(**state["model_config"]))
        model.load_state_dict(state["model"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise ValueError(
            f"{path}: its entropy model does not load ({type(err).__name__}: {err})"
        ) from None
    return model


def _own_model(run: RunInfo, episodes: Episodes) -> TrajectoryEntropyModel | None:
    """The run's learned entropy model: in its ``model.pt`` (the TERL scripts' runs), or in
    ``terl_model.pt`` beside it (a reward wrapper's, e.g. examples/sb3_study.py's runs).

    Raises:
        UnreadableFileError: If ``model.pt`` cannot be read.
        ValueError: If it is not a policy file, or a TERL one whose entropy model is missing,
            does not load, or does not fit the run's trajectories.
    """
    path = run.policy_path
    if not path.is_file():
        return None
    state = load_torch_file(path, what="policy file")
    if not isinstance(state, dict):
        raise ValueError(
            f"policy file {path} holds a {type(state).__name__}, not the dictionary the "
            "training scripts write (save_policy): put the run's own model.pt there"
        )
    encoder = state.get("encoder")
    if not (isinstance(encoder, dict) and encoder.get("kind") == "terl"):
        wrapper_file = run.folder / WRAPPER_MODEL_FILE
        if not wrapper_file.is_file():
            return None
        model = _wrapper_model(wrapper_file)
        path = wrapper_file
        return _checked_sizes(model, episodes, path, run).eval()
    extra = state.get("extra")
    weights = extra.get("entropy_model") if isinstance(extra, dict) else None
    if not isinstance(weights, dict):
        raise ValueError(
            f"policy file {path} is a TERL policy without its entropy model "
            "(extra['entropy_model']), which the run's own bits need: put the model.pt that "
            "sac_terl.py wrote for the run there (save_policy(..., extra={'entropy_model': "
            "model.state_dict()}))"
        )
    try:
        model = TrajectoryEntropyModel(EntropyModelConfig(**encoder["config"]))
        model.load_state_dict(weights)
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise ValueError(
            f"policy file {path}: its entropy model does not load ({type(err).__name__}: "
            f"{err}): put the model.pt that sac_terl.py wrote for the run there"
        ) from None
    return _checked_sizes(model, episodes, path, run).eval()


def _checked_sizes(
    model: TrajectoryEntropyModel, episodes: Episodes, path: Path, run: RunInfo
) -> TrajectoryEntropyModel:
    sizes = (model.config.obs_dim, model.config.action_dim)
    recorded = (episodes.states.shape[1], episodes.actions.shape[1])
    if sizes != recorded:
        raise ValueError(
            f"{path}: its entropy model reads states and actions of {sizes} numbers, "
            f"but {run.trajectories_path} holds {recorded}: the two files are of different runs"
        )
    return model


def _bits(model: TrajectoryEntropyModel, episodes: Episodes) -> float:
    log_q = trajectory_log_q(model, episodes.states, episodes.actions, episodes.lengths.tolist())
    return float(-log_q.mean() / LOG_2) if log_q.size else float("nan")


def train_shared_predictor(
    episodes: Sequence[Episodes],
    *,
    epochs: float = 20.0,
    max_updates: int = 5_000,
    batch_size: int = 256,
    learning_rate: float = 3e-4,
    seed: int = 0,
) -> TrajectoryEntropyModel:
    """A fresh entropy model fit by maximum likelihood to the pooled transitions.

    Args:
        episodes: Each run's training episodes.
        epochs: Passes over the pool (in expectation: batches are drawn with replacement).
        max_updates: At most this many Adam steps, whatever the pool's size.
        batch_size: Transitions per step, drawn uniformly from the pool.
        learning_rate: Adam learning rate.
        seed: Seeds the initialization and the batches.
    """
    pool = [
        np.concatenate(parts) for parts in zip(*(e.transitions() for e in episodes), strict=True)
    ]
    updates = min(max_updates, max(1, math.ceil(epochs * len(pool[0]) / batch_size)))
    obs_dim, action_dim = pool[0].shape[1], pool[1].shape[1]
    generator = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = TrajectoryEntropyModel(EntropyModelConfig(obs_dim=obs_dim, action_dim=action_dim))
    optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate)
    tensors = [torch.from_numpy(p) for p in pool]
    for _ in range(updates):
        idx = torch.randint(len(tensors[0]), (batch_size,), generator=generator)
        loss = model.loss(*(t[idx] for t in tensors))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return model.eval()


def measure_predictability(
    runs: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    *,
    epochs: float = 20.0,
    max_updates: int = 5_000,
    seed: int = 0,
    threads: int | None = 1,
    on_bad_run: Callable[[RunInfo, Exception], None] | None = None,
) -> list[RunBits]:
    """Bits per step of every run's held-out evaluation actions, own and shared predictor.

    Reads each run's ``eval_trajectories.npz`` (the final evaluation of training: the same reset
    seeds for every run); per task, trains one shared predictor on the first half of every run's
    episodes and scores the second half.

    A run whose trajectories hold NaN or infinite numbers is left out before the shared
    predictor is trained (one such run would make every run's bits NaN): with a warning naming
    it and where its numbers are not finite, or through ``on_bad_run``.

    Args:
        runs: Run folders, or folders above them.
        epochs: Passes of each task's shared predictor over its pooled training transitions.
        max_updates: At most this many Adam steps per shared predictor.
        seed: Seeds the shared predictors.
        threads: Torch CPU threads while training (``None``: leave torch's setting).
        on_bad_run: Called with a run that cannot be scored (its ``eval_trajectories.npz`` or
            ``model.pt`` cannot be read or does not fit its task, it has fewer than 2 episodes,
            or its numbers are not finite) and the error; that run is then left out and the
            others are scored. ``None``: the error is raised, except for non-finite numbers,
            which are warned about.

    Raises:
        FileNotFoundError: If no run with ``eval_trajectories.npz`` is found.
        UnreadableFileError: If a run's trajectories or policy file cannot be read.
        ValueError: If a run has fewer than 2 evaluation episodes, its files do not fit its
            task, the runs of one task differ in their sizes, or no run is left to score.
    """
    infos = find_runs(runs, needs=TRAJECTORIES_FILE)
    by_task: dict[str, list[_Scorable]] = defaultdict(list)
    for info in infos:
        try:
            episodes = _read_episodes(info)
            try:
                train, held_out = episodes.split()
            except ValueError as err:
                raise ValueError(f"{info.trajectories_path}: {err}") from None
            own = _own_model(info, episodes)
        except ValueError as err:  # UnreadableFileError and NonFiniteDataError among them
            if on_bad_run is not None:
                on_bad_run(info, err)
            elif isinstance(err, NonFiniteDataError):
                warnings.warn(f"{info.run} left out: {err}", stacklevel=2)
            else:
                raise
            continue
        by_task[info.task].append(_Scorable(info, train, held_out, own))
    if not by_task:
        raise ValueError(
            f"none of the {len(infos)} run(s) could be scored (each was reported above)"
        )
    results: list[RunBits] = []
    with torch_threads(threads):
        for task, scorable in by_task.items():
            _check_sizes(task, scorable)
            shared = train_shared_predictor(
                [s.train for s in scorable], epochs=epochs, max_updates=max_updates, seed=seed
            )
            for s in scorable:
                info = s.info
                results.append(
                    RunBits(
                        run=info.run,
                        task=info.task,
                        method=info.method,
                        seed=info.seed,
                        own_bits=float("nan") if s.own is None else _bits(s.own, s.held_out),
                        shared_bits=_bits(shared, s.held_out),
                        steps=int((s.held_out.lengths - 1).clip(min=0).sum()),
                    )
                )
    return results


@dataclass(frozen=True)
class _Scorable:
    """A run read and checked: its training and held-out episodes, and its own predictor."""

    info: RunInfo
    train: Episodes
    held_out: Episodes
    own: TrajectoryEntropyModel | None


def _check_sizes(task: str, scorable: Sequence[_Scorable]) -> None:
    """Refuse to pool runs of one task whose states or actions differ in size."""
    sizes: dict[tuple[int, int], list[RunInfo]] = defaultdict(list)
    for s in scorable:
        sizes[(s.train.states.shape[1], s.train.actions.shape[1])].append(s.info)
    if len(sizes) > 1:
        groups = "; ".join(
            f"{obs} and {action} in {', '.join(f'{r.run} ({r.env_id})' for r in infos)}"
            for (obs, action), infos in sizes.items()
        )
        raise ValueError(
            f"the runs of {task} cannot share a predictor: their states and actions differ in "
            f"size ({groups}); they were trained on different envs: analyse them separately"
        )


def write_predictability(results: Iterable[RunBits], path: str | os.PathLike[str]) -> Path:
    """Write the results as CSV (one row per run) atomically."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(COLUMNS)
    for r in results:
        seed = "" if r.seed is None else r.seed
        own, shared = f"{r.own_bits:.6g}", f"{r.shared_bits:.6g}"
        writer.writerow([r.run, r.task, r.method, seed, own, shared, r.steps])
    return atomic_write_text(path, buffer.getvalue())


def read_predictability(path: str | os.PathLike[str]) -> list[RunBits]:
    """Read a CSV written by :func:`write_predictability`.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If its header is not :data:`COLUMNS` (another CSV, e.g. a robustness one).
    """
    rows = read_csv_rows(path, COLUMNS, "predictability", written_by="terl predictability")
    return [
        RunBits(
            **run_fields(row),
            own_bits=float(row["own_bits"]),
            shared_bits=float(row["shared_bits"]),
            steps=int(row["steps"]),
        )
        for row in rows
    ]


def _cell(values: Sequence[float]) -> str:
    finite = [v for v in values if np.isfinite(v)]
    if not finite:
        return "-"
    mean, half = mean_ci(finite)
    return f"{mean:.2f}" if not np.isfinite(half) else f"{mean:.2f} ± {half:.2f}"


def predictability_table(results: Sequence[RunBits]) -> str:
    """A Markdown table: per task and method, mean bits per step ± 90% CI over seeds.

    Example:
        >>> rows = [RunBits("a", "walker-walk", "sac", 1, float("nan"), 3.0, 10),
        ...         RunBits("b", "walker-walk", "sac", 2, float("nan"), 5.0, 10)]
        >>> print(predictability_table(rows))
        | task | method | bits per step, shared predictor | bits per step, own predictor | runs |
        | --- | --- | --- | --- | --- |
        | Walker Walk | SAC | 4.00 ± 6.31 | - | 2 |
    """
    lines = [
        "| task | method | bits per step, shared predictor | bits per step, own predictor | runs |",
        "| --- | --- | --- | --- | --- |",
    ]
    for task in order_tasks(r.task for r in results):
        of_task = [r for r in results if r.task == task]
        for method in order_methods(r.method for r in of_task):
            rows = [r for r in of_task if r.method == method]
            shared = _cell([r.shared_bits for r in rows])
            own = _cell([r.own_bits for r in rows])
            label = f"| {task_label(task)} | {method_label(method)} | {shared} | {own} |"
            lines.append(f"{label} {len(rows)} |")
    return "\n".join(lines)
