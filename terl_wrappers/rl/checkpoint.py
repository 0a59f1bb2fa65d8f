"""A run's checkpoint, ``checkpoint.pt``: everything ``--resume`` needs to go on bit for bit.

:func:`save_checkpoint` writes the modules, optimizers and tensors a script names, its replay
buffer, its step and episode and every RNG; :func:`load_checkpoint` restores them into the same
objects, once it has checked that the file fits the run. :class:`RunCheckpoint` binds the two to
a run's folder, arguments and state, so that a script's loop calls ``save`` and ``load`` alone.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import KW_ONLY, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from terl_wrappers.io import atomic_torch_save, check_format_version, load_torch_file
from terl_wrappers.rl.args import SACArgs
from terl_wrappers.rl.replay import ReplayBuffer
from terl_wrappers.rl.run_folder import RunFolder

CHECKPOINT_FORMAT = "terl-wrappers/run-checkpoint"
#: The layout of a run checkpoint that :func:`load_checkpoint` reads.
CHECKPOINT_VERSION = 1


def _rng_state(np_rng: np.random.Generator) -> dict[str, Any]:
    state: dict[str, Any] = {"torch": torch.get_rng_state(), "numpy": np_rng.bit_generator.state}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any], np_rng: np.random.Generator) -> None:
    torch.set_rng_state(state["torch"])
    np_rng.bit_generator.state = state["numpy"]
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(
    path: str | os.PathLike[str],
    *,
    step: int,
    episode: int,
    args: Any,
    stateful: dict[str, Any],
    replay: ReplayBuffer,
    np_rng: np.random.Generator,
    script: str | None = None,
) -> Path:
    """Write everything a resumed run needs, atomically.

    Args:
        path: The checkpoint file.
        step: Env steps taken; the run resumes here.
        episode: Index of the next training episode (its reset seed follows from it).
        args: The run's arguments (a dataclass), compared with a resumed run's.
        stateful: Named modules and optimizers (saved by ``state_dict()``) and tensors such as
            ``log_temperature`` (saved as values).
        replay: The replay buffer (its stored part and its sampler's RNG).
        np_rng: The script's NumPy generator; the torch (and CUDA) RNG states are saved too.
        script: The name of the script that writes it, which :func:`load_checkpoint` checks.
    """
    state = {
        name: obj.detach().clone() if isinstance(obj, torch.Tensor) else obj.state_dict()
        for name, obj in stateful.items()
    }
    return atomic_torch_save(
        {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "script": script,
            "step": step,
            "episode": episode,
            "args": dataclasses.asdict(args),
            "state": state,
            "replay": replay.state_dict(),
            "rng": _rng_state(np_rng),
        },
        path,
    )


def load_checkpoint(
    path: str | os.PathLike[str],
    *,
    stateful: dict[str, Any],
    replay: ReplayBuffer,
    np_rng: np.random.Generator,
    script: str | None = None,
    args: SACArgs | None = None,
) -> tuple[int, int]:
    """Restore what :func:`save_checkpoint` wrote into the same objects.

    Nothing is restored unless the checkpoint fits: written by ``script``, with the same entries
    as ``stateful``, and (given ``args``) with the same settings outside ``SACArgs.RESUMABLE``
    and a step below ``args.total_timesteps``.

    Returns:
        ``(step, episode)`` to continue from.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If it is not a run checkpoint, is one of another format version
            (:data:`CHECKPOINT_VERSION` is the one read), or does not fit (the message says how).
    """
    ckpt = load_torch_file(path, what="run checkpoint")
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a terl-wrappers run checkpoint")
    # Checkpoints written before versions were recorded have version 1's layout.
    check_format_version(path, ckpt.get("version", 1), "run checkpoint", CHECKPOINT_VERSION)
    writer = ckpt.get("script")  # None in checkpoints of older versions
    if script is not None and writer is not None and writer != script:
        raise ValueError(
            f"{path} was written by another script ({writer}.py), not {script}.py: resume it "
            f"with {writer}.py, or choose another --run-name / --output-dir"
        )
    missing = sorted(set(stateful) - set(ckpt["state"]))
    if missing:
        raise ValueError(f"{path} was written by another script: it has no {missing}")
    unknown = sorted(set(ckpt["state"]) - set(stateful))
    if unknown:
        raise ValueError(f"{path} was written by another script: it also holds {unknown}")
    if args is not None:
        conflicts = args.resume_conflicts(ckpt["args"])
        if conflicts:
            raise ValueError(
                f"--resume: settings that would change the run differ from those in {path}:\n  "
                + "\n  ".join(conflicts)
                + "\nresume with the run's settings, or start another run (--run-name)"
            )
        if ckpt["step"] >= args.total_timesteps:
            raise ValueError(
                f"--resume: {path} is at step {ckpt['step']}, not below --total-timesteps "
                f"{args.total_timesteps}; pass a larger --total-timesteps to continue"
            )
    # Before any state changes: a network of another size would fail halfway, in torch's terms.
    resized = [
        f"{name}.{key} {tuple(saved.shape)} -> {tuple(mine.shape)}"
        for name, obj in stateful.items()
        if isinstance(obj, nn.Module)
        for key, mine in obj.state_dict().items()
        if (saved := ckpt["state"][name].get(key)) is not None and saved.shape != mine.shape
    ]
    if resized:
        raise ValueError(
            f"--resume: the networks in {path} have other sizes than this run's:\n  "
            + "\n  ".join(resized[:4])
            + "\nresume with the run's sizes. A checkpoint written before --terl-hidden-dim and "
            "--rpc-hidden-dim existed took their width from --hidden-dim: pass it to them too"
        )
    for name, obj in stateful.items():
        if isinstance(obj, torch.Tensor):
            with torch.no_grad():
                obj.copy_(ckpt["state"][name])
        else:
            obj.load_state_dict(ckpt["state"][name])
    replay.load_state_dict(ckpt["replay"])
    _set_rng_state(ckpt["rng"], np_rng)
    return int(ckpt["step"]), int(ckpt["episode"])


@dataclass(eq=False)
class RunCheckpoint:
    """A run's checkpoint: :func:`save_checkpoint` and :func:`load_checkpoint` bound to its
    folder, arguments and state.

    Attributes:
        folder: The run folder (the file, and the script that writes it).
        args: The run's arguments, stored and, on resume, compared with the stored ones.
        stateful: Named modules, optimizers and tensors (as for :func:`save_checkpoint`).
        replay: The replay buffer.
        np_rng: The script's NumPy generator.
    """

    folder: RunFolder
    args: SACArgs
    _: KW_ONLY
    stateful: dict[str, Any]
    replay: ReplayBuffer
    np_rng: np.random.Generator

    def save(self, step: int, episode: int) -> Path:
        """Write the checkpoint of ``step`` env steps, before training episode ``episode``;
        then call the folder's ``checkpoint_listeners``."""
        path = save_checkpoint(self.folder.checkpoint, step=step, episode=episode, **self._run())
        for listener in self.folder.checkpoint_listeners:
            listener(step)
        return path

    def load(self) -> tuple[int, int]:
        """Restore the state; return ``(step, episode)`` to continue from.

        Raises:
            ValueError: If the checkpoint is another script's, was written with settings that
                would change the run, or is not below ``--total-timesteps`` (the message lists
                the differences).
        """
        return load_checkpoint(self.folder.checkpoint, **self._run())

    def _run(self) -> dict[str, Any]:
        """The run's side of :func:`save_checkpoint` and :func:`load_checkpoint`, the same for
        both."""
        return {
            "args": self.args,
            "stateful": self.stateful,
            "replay": self.replay,
            "np_rng": self.np_rng,
            "script": self.folder.script,
        }
