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
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from terl_wrappers.analysis.runs import (
    TRAJECTORIES_FILE,
    RunInfo,
    find_runs,
    method_label,
    order_methods,
    order_tasks,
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
from terl_wrappers.io import UnreadableFileError, atomic_write_text, load_torch_file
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


@functools.cache
def _action_normalizer(env_id: str) -> ActionNormalizer:
    """The action bounds of a task: one env made per task, not one per run."""
    env = make_env(env_id)
    try:
        return ActionNormalizer(env.action_space)
    finally:
        env.close()


def _read_episodes(run: RunInfo) -> Episodes:
    path = run.trajectories_path
    try:
        with np.load(path) as data:
            states, actions, lengths = data["states"], data["actions"], data["lengths"]
    except (OSError, KeyError, ValueError) as err:
        raise UnreadableFileError(f"{path}: not a readable trajectories file ({err})") from err
    if not run.env_id:
        raise ValueError(f"{run.folder}: the run's task id is unknown (no summary.json)")
    scaler = _action_normalizer(run.env_id)
    normalized = np.stack([scaler.to_normalized(a) for a in actions]).astype(np.float32)
    return Episodes(states.astype(np.float32), normalized, lengths.astype(np.int64))


def _own_model(run: RunInfo) -> TrajectoryEntropyModel | None:
    """The run's learned entropy model, if its ``model.pt`` holds one (TERL runs)."""
    if not run.policy_path.is_file():
        return None
    state = load_torch_file(run.policy_path, what="policy file")
    encoder = state.get("encoder") if isinstance(state, dict) else None
    extra = state.get("extra") or {}
    if not (isinstance(encoder, dict) and encoder.get("kind") == "terl"):
        return None
    model = TrajectoryEntropyModel(EntropyModelConfig(**encoder["config"]))
    model.load_state_dict(extra["entropy_model"])
    return model.eval()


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
) -> list[RunBits]:
    """Bits per step of every run's held-out evaluation actions, own and shared predictor.

    Reads each run's ``eval_trajectories.npz`` (the final evaluation of training: the same reset
    seeds for every run); per task, trains one shared predictor on the first half of every run's
    episodes and scores the second half.

    Args:
        runs: Run folders, or folders above them.
        epochs: Passes of each task's shared predictor over its pooled training transitions.
        max_updates: At most this many Adam steps per shared predictor.
        seed: Seeds the shared predictors.
        threads: Torch CPU threads while training (``None``: leave torch's setting).

    Raises:
        FileNotFoundError: If no run with ``eval_trajectories.npz`` is found.
        UnreadableFileError: If a run's trajectories or policy file cannot be read.
        ValueError: If a run has fewer than 2 evaluation episodes.
    """
    infos = find_runs(runs, needs=TRAJECTORIES_FILE)
    by_task: dict[str, list[RunInfo]] = defaultdict(list)
    for info in infos:
        by_task[info.task].append(info)
    results: list[RunBits] = []
    with torch_threads(threads):
        for task_runs in by_task.values():
            halves = [_read_episodes(info).split() for info in task_runs]
            shared = train_shared_predictor(
                [train for train, _ in halves], epochs=epochs, max_updates=max_updates, seed=seed
            )
            for info, (_, held_out) in zip(task_runs, halves, strict=True):
                own = _own_model(info)
                results.append(
                    RunBits(
                        run=info.run,
                        task=info.task,
                        method=info.method,
                        seed=info.seed,
                        own_bits=float("nan") if own is None else _bits(own, held_out),
                        shared_bits=_bits(shared, held_out),
                        steps=int((held_out.lengths - 1).clip(min=0).sum()),
                    )
                )
    return results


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
    """Read a CSV written by :func:`write_predictability`."""
    with open(path, newline="") as f:
        return [
            RunBits(
                run=row["run"],
                task=row["task"],
                method=row["method"],
                seed=int(row["seed"]) if row["seed"] else None,
                own_bits=float(row["own_bits"]),
                shared_bits=float(row["shared_bits"]),
                steps=int(row["steps"]),
            )
            for row in csv.DictReader(f)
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
