"""Finding run folders and naming their task, method and seed.

A run folder is what the CleanRL-style scripts write, ``runs/<task>__<script>__seed<seed>/``:
TensorBoard events, ``model.pt``, ``eval_trajectories.npz`` and ``summary.json``. The analysis
tools accept a run folder, a file in it (``model.pt``, ``eval_trajectories.npz``), or any folder
above run folders (e.g. ``runs/``), which is searched recursively.
"""

from __future__ import annotations

import json
import os
import re
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
import torch

from terl_wrappers.io import UnreadableFileError, load_torch_file, unreadable

#: File names inside a run folder.
POLICY_FILE = "model.pt"
TRAJECTORIES_FILE = "eval_trajectories.npz"
SUMMARY_FILE = "summary.json"
EVENTS_GLOB = "events.out.tfevents.*"

#: Display names of the scripts' ``algorithm`` strings (others are shown as they are).
METHOD_LABELS: dict[str, str] = {
    "sac_terl": "TERL",
    "sac_rpc": "RPC",
    "rpc_orig": "RPC-Orig",
    "sac_lzsac": "LZ-SAC",
    "sac": "SAC",
}
#: Order of the methods in tables and legends (the paper's); unknown methods follow, sorted.
METHOD_ORDER: tuple[str, ...] = ("sac_terl", "sac_rpc", "rpc_orig", "sac_lzsac", "sac")
#: Order of the paper's tasks (short names as in run folder names); unknown tasks follow, sorted.
TASK_ORDER: tuple[str, ...] = (
    "H1Walk",
    "hopper-stand",
    "walker-walk",
    "cheetah-run",
    "humanoid-walk",
    "quadruped-walk",
)

_Loaded = TypeVar("_Loaded")

_RUN_NAME = re.compile(r"^(?P<task>.+)__(?P<method>.+)__seed(?P<seed>-?\d+)$")


def task_name(env_id: str) -> str:
    """The short task name of a Gymnasium id, as in run folder names.

    Example:
        >>> task_name("dm_control/cheetah-run-v0"), task_name("terl/H1Walk-v0")
        ('cheetah-run', 'H1Walk')
    """
    return re.sub(r"-v\d+$", "", env_id.split("/")[-1])


def task_label(task: str) -> str:
    """A task's display name.

    Example:
        >>> task_label("cheetah-run"), task_label("H1Walk")
        ('Cheetah Run', 'H1 Walk')
    """
    words = re.sub(r"(?<=[a-z0-9])(?=[A-Z])", " ", task).replace("-", " ").replace("_", " ")
    return " ".join(w[:1].upper() + w[1:] for w in words.split())


def method_label(method: str) -> str:
    """A method's display name (``"sac_terl"`` -> ``"TERL"``)."""
    return METHOD_LABELS.get(method, method)


def _ordered(values: Iterable[str], order: Sequence[str]) -> list[str]:
    unique = set(values)
    known = [v for v in order if v in unique]
    return known + sorted(unique - set(order))


def order_methods(methods: Iterable[str]) -> list[str]:
    """Methods in the paper's order, then the others sorted."""
    return _ordered(methods, METHOD_ORDER)


def order_tasks(tasks: Iterable[str]) -> list[str]:
    """Tasks in the paper's order, then the others sorted."""
    return _ordered(tasks, TASK_ORDER)


@dataclass(frozen=True)
class RunInfo:
    """What the analysis tools need to know about one run.

    Attributes:
        run: The run's name (its folder's name); unique among the runs analysed together.
        task: Short task name (``"cheetah-run"``).
        method: The method: the middle part of a ``<task>__<method>__seed<n>`` folder name (a
            sweep's variant, e.g. ``"sac_terl_alpha0"``), else the training script's
            ``algorithm`` (``"sac"``, ``"sac_terl"``, ...).
        seed: The training seed, or ``None`` if unknown.
        env_id: The Gymnasium id, or ``""`` if unknown.
        folder: The run folder.
        policy: The policy file, if it is not ``folder/model.pt``.
    """

    run: str
    task: str
    method: str
    seed: int | None
    env_id: str
    folder: Path
    policy: Path | None = None

    @property
    def policy_path(self) -> Path:
        """The run's policy file (``model.pt`` unless another file was given)."""
        return self.policy if self.policy is not None else self.folder / POLICY_FILE

    @property
    def trajectories_path(self) -> Path:
        """``eval_trajectories.npz`` of the run."""
        return self.folder / TRAJECTORIES_FILE

    @classmethod
    def from_folder(cls, folder: str | os.PathLike[str], policy: Path | None = None) -> RunInfo:
        """Read a run's metadata from ``summary.json``, ``model.pt`` and the folder's name.

        Args:
            folder: The run folder.
            policy: The policy file, if it is not ``folder/model.pt``.

        Raises:
            ValueError: If the method or the task cannot be found out, or ``summary.json`` is
                corrupt.
        """
        folder = Path(folder)
        meta: dict[str, Any] = {}
        summary = folder / SUMMARY_FILE
        if summary.is_file() and policy is None:
            try:
                meta.update(json.loads(summary.read_text()))
            except (json.JSONDecodeError, UnicodeDecodeError, TypeError, ValueError) as err:
                # TypeError/ValueError: valid JSON that is not an object (a list, a number).
                raise ValueError(f"{summary} is not a run summary (a JSON object): {err}") from None
        policy_path = policy if policy is not None else folder / POLICY_FILE
        if ("algorithm" not in meta or "env_id" not in meta) and policy_path.is_file():
            try:
                state = load_torch_file(policy_path, what="policy file")
            except UnreadableFileError:
                state = None  # the folder's name may tell; whoever loads the policy reports it
            if isinstance(state, dict):
                meta.setdefault("algorithm", state.get("algorithm"))
                meta.setdefault("env_id", state.get("env_id"))
        match = _RUN_NAME.match(folder.name)
        env_id = meta.get("env_id") or ""
        # The folder's name names the method (a sweep's variant of a script, say); the script's
        # algorithm does where the name does not follow the pattern.
        method = (match["method"] if match else None) or meta.get("algorithm")
        task = task_name(env_id) if env_id else (match["task"] if match else None)
        seed = meta.get("seed")
        if seed is None and match:
            seed = int(match["seed"])
        if method is None or task is None:
            raise ValueError(
                f"cannot tell the method and task of {folder}: it has no {SUMMARY_FILE} or "
                f"{POLICY_FILE}, and its name is not <task>__<script>__seed<seed>"
            )
        renamed = policy is not None and policy.name != POLICY_FILE
        return cls(
            run=policy.stem if renamed else folder.name,
            task=task,
            method=str(method),
            seed=None if seed is None else int(seed),
            env_id=str(env_id),
            folder=folder,
            policy=policy,
        )


def run_cells(result: Any) -> list[str]:
    """The first cells of a results CSV's row: the run, task, method and seed of ``result``
    (an empty cell for an unknown seed)."""
    return [result.run, result.task, result.method, "" if result.seed is None else str(result.seed)]


def run_fields(row: Mapping[str, str]) -> dict[str, Any]:
    """The run, task, method and seed of a results CSV's row, as a result's fields."""
    return {
        "run": row["run"],
        "task": row["task"],
        "method": row["method"],
        "seed": int(row["seed"]) if row["seed"] else None,
    }


def _search(path: Path, pattern: str) -> tuple[bool, list[Path]]:
    """Whether ``path`` itself holds a file matching ``pattern``, and the folders below it that
    do, sorted."""
    own = any(p.is_file() for p in path.glob(pattern))
    below = sorted({p.parent for p in path.rglob(pattern) if p.is_file() and p.parent != path})
    return own, below


def _described(needs: str) -> str:
    return "TensorBoard event files" if needs == "events" else f"a {needs}"


def find_runs(
    paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]], *, needs: str
) -> list[RunInfo]:
    """The runs named by ``paths``: run folders, files in them, or folders above them.

    A folder is searched recursively: it is a run if it holds the needed file itself, and
    every folder below it that holds one is a run too. A folder that holds the file *and* run
    folders below it (``--run-name .`` wrote a run into ``runs/`` itself, or a stray
    ``model.pt`` lies there) gives all of them, with a warning naming the folder.

    Args:
        paths: One path or several.
        needs: The file a run must hold to count: ``"model.pt"``, ``"eval_trajectories.npz"``,
            or ``"events"`` (TensorBoard event files).

    Raises:
        FileNotFoundError: If a path does not exist, or holds no run with the needed file.
        ValueError: If two runs have the same name (their folders' names must differ), or a
            folder with run folders below it holds the needed file but is no run itself.
    """
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    pattern = EVENTS_GLOB if needs == "events" else needs
    runs: list[RunInfo] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise FileNotFoundError(f"{path} does not exist")
        if path.is_file():
            is_policy = needs == POLICY_FILE and path.suffix == ".pt"
            if not (is_policy or path.match(pattern)):
                raise FileNotFoundError(f"{path}: expected a run folder or a {needs} file")
            # A policy file other than model.pt is its own run, named after the file.
            policy = path if is_policy and path.name != POLICY_FILE else None
            runs.append(RunInfo.from_folder(path.parent, policy=policy))
            continue
        own, below = _search(path, pattern)
        if not own and not below:
            raise FileNotFoundError(f"no run folder with {needs} at or below {path}")
        if own and below:
            try:
                itself = RunInfo.from_folder(path)
            except ValueError as err:
                raise ValueError(
                    f"{path} holds {_described(needs)} of its own beside {len(below)} run "
                    f"folder(s) below it, but is no run: {err}. Move the stray file out of "
                    f"{path}, or name the run folders instead of {path}"
                ) from None
            warnings.warn(
                f"{path} holds {_described(needs)} of its own and {len(below)} run folder(s) "
                f"below it: analysing all {len(below) + 1}, {path} itself as the run "
                f"{itself.run!r}. If that file is stray, move it out of {path}",
                stacklevel=2,
            )
            runs.append(itself)
        elif own:
            runs.append(RunInfo.from_folder(path))
        runs.extend(RunInfo.from_folder(folder) for folder in below)
    names = [r.run for r in runs]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(
            f"several runs are named {duplicates}: run names (folder names) must be unique "
            "among the runs analysed together"
        )
    return runs


def read_trajectories(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States, actions and episode lengths of a run's ``eval_trajectories.npz``.

    Read without pickles (``allow_pickle=False``): an archive holding Python objects is refused.

    Raises:
        FileNotFoundError: If the file does not exist.
        UnreadableFileError: If it is not such an archive (empty, truncated, corrupt, foreign,
            or without ``states``, ``actions`` and ``lengths``); the message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"evaluation trajectories not found: {path} is not a file")
    try:
        with np.load(path, allow_pickle=False) as data:
            return data["states"], data["actions"], data["lengths"]
    except MemoryError:
        raise
    except Exception as err:  # numpy and zipfile raise many kinds; each means the same here
        raise unreadable(path, "evaluation trajectories", f"{type(err).__name__}: {err}") from None


def observation_size(policy: torch.nn.Module) -> int | None:
    """The size of the flat observation a :class:`~terl_wrappers.rl.Policy` takes.

    That is the input of its encoder's first linear layer, or of its actor's without an
    encoder; ``None`` if it has no linear layer. A policy that is no torch module (e.g. a
    :class:`~terl_wrappers.rl.external.CallablePolicy`) says it with ``observation_dim``, or
    ``None`` if it does not know.
    """
    if not isinstance(policy, torch.nn.Module):
        return getattr(policy, "observation_dim", None)
    encoder = getattr(policy, "encoder", None)
    first = encoder if encoder is not None and not isinstance(encoder, torch.nn.Identity) else None
    for module in (first or getattr(policy, "actor", policy)).modules():
        if isinstance(module, torch.nn.Linear):
            return int(module.in_features)
    return None


def check_policy_fits(
    policy: torch.nn.Module,
    env: gym.Env[Any, Any],
    *,
    policy_path: str | os.PathLike[str],
    env_id: str,
    trained_on: str,
) -> None:
    """Refuse to run a policy on an env whose observation or action size is not its own.

    Args:
        policy: The policy (:func:`~terl_wrappers.rl.load_policy`).
        env: The env it is to act in (as :func:`~terl_wrappers.make_env` makes it).
        policy_path: Its file, for the message.
        env_id: The env's id, for the message.
        trained_on: The task the policy was trained on, for the message.

    Raises:
        ValueError: If the sizes differ, naming the file, both tasks and the sizes.
    """
    wants_obs = observation_size(policy)
    wants_action = getattr(getattr(policy, "actor", None), "config", {}).get(
        "action_dim", getattr(policy, "action_dim", None)
    )
    has_obs = gym.spaces.flatdim(env.observation_space)
    has_action = gym.spaces.flatdim(env.action_space)
    differ = []
    if wants_obs is not None and wants_obs != has_obs:
        differ.append(f"observations of {wants_obs} numbers, {env_id} gives {has_obs}")
    if wants_action is not None and wants_action != has_action:
        differ.append(f"actions of {wants_action} numbers, {env_id} takes {has_action}")
    if differ:
        raise ValueError(
            f"policy file {policy_path} (trained on {trained_on}) does not fit {env_id}: it "
            f"uses {' and '.join(differ)}. Run it on its own task (leave out --env-id / env_id), "
            "or on a task with the same observation and action sizes"
        )


def skipping_bad_runs(
    runs: Iterable[RunInfo],
    load: Callable[[RunInfo], _Loaded],
    on_bad_run: Callable[[RunInfo, Exception], None] | None,
) -> Iterator[tuple[RunInfo, _Loaded]]:
    """Each run with what ``load`` makes of it, leaving out the runs it fails on.

    A run whose ``load`` raises (a corrupt, empty or foreign file, a task that cannot be made)
    is passed to ``on_bad_run`` with the error and left out, so that the other runs go on;
    without ``on_bad_run`` the error is raised. What the caller does with a loaded run is not
    guarded: its errors are raised.
    """
    for run in runs:
        try:
            loaded = load(run)
        except Exception as err:  # whatever is wrong with the run, it cannot be done
            if on_bad_run is None:
                raise
            on_bad_run(run, err)
            continue
        yield run, loaded


@contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run the block with ``threads`` torch CPU threads, then restore the previous count.

    Rollouts run the policy on one observation at a time; for such tiny matrix products torch's
    intra-op threads cost more than they save, and on a loaded machine far more (measured here:
    80 us per action with 1 thread, 7-15 ms with 2 threads while another process used the
    cores). ``None`` leaves torch's setting alone.

    Raises:
        ValueError: If ``threads`` is not positive.
    """
    if threads is None:
        yield
        return
    if threads < 1:
        raise ValueError(f"torch threads must be positive, got {threads}")
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
