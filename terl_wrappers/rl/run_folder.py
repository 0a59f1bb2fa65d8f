"""A run's folder, ``output_dir/run_name/``: who holds it, what it holds, and the outputs a
finished run writes there (``model.pt``, ``eval_trajectories.npz``, ``summary.json``)."""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from terl_wrappers.io import atomic_write_text
from terl_wrappers.rl.args import SACArgs, check_run_name
from terl_wrappers.rl.evaluation import EvalResult
from terl_wrappers.rl.policy import Policy, save_policy


class RunFolder:
    """``output_dir/run_name/`` and the files a run writes there.

    * ``events.out.tfevents.*``: TensorBoard logs;
    * ``checkpoint.pt``: everything ``--resume`` needs, rewritten atomically;
    * ``model.pt``: the final policy (read by :func:`terl_wrappers.rl.load_policy`);
    * ``eval_trajectories.npz``: the final evaluation's states, actions and rewards;
    * ``summary.json``: the final numbers;
    * ``videos/train-episode-<n>.mp4``: training episodes, under ``--capture-video``;
    * ``wandb_id``: the id of the Weights & Biases run of ``--track`` (its files are in
      ``wandb/`` beside the run folders);
    * ``.lock``: held while a process runs the run, so that no second one starts or resumes it.

    A folder with neither a checkpoint nor a summary holds what a run stopped before its first
    checkpoint left (logs, partial outputs): starting it again, with or without ``--resume``,
    clears those and trains from step 0. Temporary files of a write cut short by a kill are
    removed at every start.

    Raises:
        FileExistsError: If the folder holds a checkpoint or a finished run and ``resume`` is
            not set.
        FileNotFoundError: If ``resume`` is set and the folder holds no run.
        RuntimeError: If another process holds the folder's lock.
        ValueError: If ``args.run_name`` is not one folder name (:func:`check_run_name`).

    Attributes:
        path: The run's folder.
        script: The name of the script that runs it.
        resume: Whether the run continues from its checkpoint (``--resume`` and one is there).
        checkpoint: ``path / "checkpoint.pt"``.
        model: ``path / "model.pt"``.
        trajectories: ``path / "eval_trajectories.npz"``.
        summary: ``path / "summary.json"``.
        checkpoint_listeners: Called with the step of each checkpoint :class:`RunCheckpoint`
            writes, once it is written (:class:`RunLogger` hands ``--track``'s rows to W&B so).
    """

    def __init__(self, args: SACArgs, script: str) -> None:
        check_run_name(args.run_name)  # also when a caller skipped args.validate()
        self.path = Path(args.output_dir) / (args.run_name or args.default_run_name(script))
        self.script = script
        self.checkpoint = self.path / "checkpoint.pt"
        self.model = self.path / "model.pt"
        self.trajectories = self.path / "eval_trajectories.npz"
        self.summary = self.path / "summary.json"
        self.checkpoint_listeners: list[Callable[[int], None]] = []
        no_checkpoint = (
            f"--resume: no checkpoint at {self.checkpoint}; run without --resume to start"
        )
        if args.resume and not self.path.is_dir():
            raise FileNotFoundError(no_checkpoint)
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = _lock(self.path / ".lock")  # held while this object lives
        outputs = (self.checkpoint, self.model, self.trajectories, self.summary)
        for output in outputs:  # io.atomic_write's temporary files, left by a kill
            for temporary in self.path.glob(f".{output.name}.*.tmp"):
                temporary.unlink()
        self.resume = args.resume and self.checkpoint.is_file()
        if not self.resume and (self.checkpoint.is_file() or self.summary.is_file()):
            if args.resume:  # a finished run that wrote no checkpoint
                raise FileNotFoundError(no_checkpoint)
            raise FileExistsError(
                f"{self.path} already holds a run: pass --resume to continue it, or choose "
                "another --run-name / --output-dir"
            )
        if args.resume and not self.resume:
            print(f"--resume: {self.path} has no checkpoint yet: starting the run from step 0")
        if not self.resume:  # clear what a run stopped before its first checkpoint left
            logs = self.path.glob("events.out.tfevents.*")
            for leftover in [*logs, self.model, self.trajectories]:
                leftover.unlink(missing_ok=True)


def _lock(path: Path) -> TextIO:
    """Hold an exclusive lock on ``path`` until the returned file closes (or the process ends).

    Raises:
        RuntimeError: If another process holds it.
    """
    handle = path.open("a")
    try:
        fcntl.lockf(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        raise RuntimeError(
            f"{path.parent} is in use: another process runs this run. Wait for it to end, or "
            "choose another --run-name / --output-dir"
        ) from None
    return handle


def write_summary(path: str | os.PathLike[str], summary: dict[str, Any]) -> Path:
    """Write the run's final numbers as JSON (atomically)."""
    return atomic_write_text(path, json.dumps(summary, indent=2, sort_keys=True) + "\n")


def write_run_outputs(
    args: SACArgs,
    script: str,
    *,
    folder: RunFolder,
    policy: Policy,
    result: EvalResult,
    encoder: dict[str, Any] | None = None,
    policy_extra: dict[str, Any] | None = None,
    summary_extra: dict[str, Any] | None = None,
    message: str = "",
) -> dict[str, Any]:
    """Write a finished run's outputs into its folder and print where they are: the policy
    (``model.pt``), the final evaluation's trajectories and ``summary.json``.

    Args:
        args: The run's arguments.
        script: The script's name, recorded as the algorithm.
        folder: The run folder.
        policy: The trained policy.
        result: The final evaluation.
        encoder: How :func:`~terl_wrappers.rl.policy.load_policy` rebuilds ``policy.encoder``.
        policy_extra: More state for ``model.pt`` (e.g. the whole entropy model).
        summary_extra: More numbers for ``summary.json``.
        message: Appended to the first printed line (what else the run learned).

    Returns:
        The summary.
    """
    save_policy(
        folder.model,
        policy,
        algorithm=script,
        env_id=args.env_id,
        encoder=encoder,
        extra=policy_extra,
    )
    result.save(folder.trajectories)
    summary = {
        "algorithm": script,
        "env_id": args.env_id,
        "seed": args.seed,
        "steps": args.total_timesteps,
        "eval_return_mean": result.mean_return,
        "eval_return_std": float(result.returns.std()),
        **(summary_extra or {}),
    }
    write_summary(folder.summary, summary)
    print(
        f"{script} on {args.env_id}: final evaluation return {result.mean_return:.1f} "
        f"+- {result.returns.std():.1f} over {args.eval_episodes} episodes{message}\n"
        f"  logs:         tensorboard --logdir {folder.path}\n"
        f"  plots:        terl plot learning {folder.path} --tag charts/episodic_return "
        f"-o {folder.path / 'returns'}\n"
        f"  policy:       {folder.model}\n"
        f"  trajectories: {folder.trajectories}"
    )
    return summary
