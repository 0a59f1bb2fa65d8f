"""A run's plumbing, shared by the scripts: its folder, torch set-up, envs, logger and outputs.

None of it is algorithm: each script's own loop calls these once each (or once per log line).
"""

from __future__ import annotations

import dataclasses
import fcntl
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from terl_wrappers.envs import make_env
from terl_wrappers.rl.args import SACArgs, check_run_name
from terl_wrappers.rl.common import (
    EvalResult,
    Policy,
    load_checkpoint,
    save_checkpoint,
    save_policy,
    write_summary,
)
from terl_wrappers.rl.replay import ReplayBuffer
from terl_wrappers.rl.tracking import Tracking
from terl_wrappers.spaces import ActionNormalizer

EVAL_SEED = 10**6
"""Reset seed of the first evaluation episode (the same episodes at every evaluation)."""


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


def setup_torch(args: SACArgs) -> torch.device:
    """Seed torch, set its CPU threads, flush denormals; return the device.

    ``--device auto`` picks CUDA when available. Denormal floats (tiny Adam moments and
    activations) make CPU arithmetic several times slower; flushing them to zero costs nothing
    measurable in learning.
    """
    torch.manual_seed(args.seed)
    torch.set_flush_denormal(True)
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    if args.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {args.device}: CUDA is not available here")
    return device


def make_envs(args: SACArgs) -> tuple[gym.Env[Any, Any], gym.Env[Any, Any], ActionNormalizer]:
    """The training env, a separate evaluation env, and the action scaler of ``args.env_id``.

    Raises:
        TypeError: If the task's action space is not a Box.
        ValueError: If an action bound is infinite.
    """
    kwargs = {"max_episode_steps": args.max_episode_steps} if args.max_episode_steps else {}
    # Rendering reads the physics without changing it: a recorded run learns the same weights.
    render_mode = "rgb_array" if args.capture_video else None
    env = make_env(args.env_id, render_mode=render_mode, **kwargs)
    eval_env = make_env(args.env_id, **kwargs)
    return env, eval_env, ActionNormalizer(env.action_space, require_bounds=True)


def record_training_video(
    env: gym.Env[Any, Any], folder: RunFolder, every: int, *, first_episode: int = 0
) -> gym.Env[Any, Any]:
    """Record training episodes ``0, every, 2 * every, ...`` as ``videos/train-episode-<n>.mp4``.

    ``env`` must render ``rgb_array`` frames (``make_envs`` makes it so under
    ``--capture-video``). A video is written when the next episode starts, or when ``env``
    closes. A resumed run numbers its episodes on from ``first_episode`` and records again what
    the interrupted run had not finished writing.
    """
    with warnings.catch_warnings():  # a resumed run's folder holds videos already, on purpose
        warnings.simplefilter("ignore")
        recorder = _TrainingVideo(
            env,
            str(folder.path / "videos"),
            episode_trigger=lambda episode: episode % every == 0,
            name_prefix="train",
            disable_logger=True,
        )
    recorder.episode_id = first_episode - 1  # RecordVideo counts resets from here
    return recorder


class _TrainingVideo(gym.wrappers.RecordVideo):
    """``RecordVideo`` that does not write the lone first frame of an episode never stepped
    (a script resets after its last episode too)."""

    def close(self) -> None:
        if self.recording and len(self.recorded_frames) <= 1:
            self.recording, self.recorded_frames = False, []
        super().close()


class RunCheckpoint:
    """A run's checkpoint: :func:`~terl_wrappers.rl.save_checkpoint` and
    :func:`~terl_wrappers.rl.load_checkpoint` bound to its folder, arguments and state.

    Args:
        folder: The run folder (the file, and the script that writes it).
        args: The run's arguments, stored and, on resume, compared with the stored ones.
        stateful: Named modules, optimizers and tensors (as for ``save_checkpoint``).
        replay: The replay buffer.
        np_rng: The script's NumPy generator.

    Attributes:
        folder: The run folder, as given.
        args: The run's arguments, as given.
        stateful: The checkpointed modules, optimizers and tensors, as given.
        replay: The replay buffer, as given.
        np_rng: The script's NumPy generator, as given.
    """

    def __init__(
        self,
        folder: RunFolder,
        args: SACArgs,
        *,
        stateful: dict[str, Any],
        replay: ReplayBuffer,
        np_rng: np.random.Generator,
    ) -> None:
        self.folder = folder
        self.args = args
        self.stateful = stateful
        self.replay = replay
        self.np_rng = np_rng

    def save(self, step: int, episode: int) -> Path:
        """Write the checkpoint of ``step`` env steps, before training episode ``episode``;
        then call the folder's ``checkpoint_listeners``."""
        path = save_checkpoint(
            self.folder.checkpoint,
            step=step,
            episode=episode,
            args=self.args,
            stateful=self.stateful,
            replay=self.replay,
            np_rng=self.np_rng,
            script=self.folder.script,
        )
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
        return load_checkpoint(
            self.folder.checkpoint,
            stateful=self.stateful,
            replay=self.replay,
            np_rng=self.np_rng,
            script=self.folder.script,
            args=self.args,
        )


class RunLogger:
    """TensorBoard scalars, the progress bar and steps per second.

    On resume, events from the interrupted run past the checkpoint's step are purged, so the
    logs read as one uninterrupted run. Under ``--track`` the same scalars go to Weights &
    Biases, each step's at the first checkpoint at or after it (:class:`Tracking`): W&B's history
    then matches TensorBoard's after any kill and resume.

    Attributes:
        writer: The TensorBoard ``SummaryWriter`` of the run's folder.
        tracking: The Weights & Biases run under ``--track``, else ``None``.
        progress: The tqdm progress bar over environment steps.
        last_return: Raw return of the last finished training episode (NaN before the first).
        last_eval: Mean return of the last evaluation (NaN before the first).
    """

    def __init__(self, folder: RunFolder, args: SACArgs, start_step: int) -> None:
        # Imported here: TensorBoard takes about 0.4 s that a script's --help does not need.
        from torch.utils.tensorboard import SummaryWriter

        # Before the SummaryWriter: a resumed run's W&B rows come from the events kept so far.
        self._track = Tracking(folder, args, start_step) if args.track else None
        self.tracking = self._track.run if self._track is not None else None
        self.writer = SummaryWriter(
            str(folder.path), purge_step=start_step + 1 if folder.resume else None
        )
        if self._track is not None:
            folder.checkpoint_listeners.append(self._checkpointed)
        if not folder.resume:
            table = "\n".join(f"|{k}|{v}|" for k, v in dataclasses.asdict(args).items())
            self.writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{table}")
        self.progress = tqdm(
            total=args.total_timesteps,
            initial=start_step,
            disable=not args.progress,
            mininterval=2.0,
            dynamic_ncols=True,
            desc=folder.path.name,
        )
        self._sps_start = (time.perf_counter(), start_step)
        self.last_return = float("nan")
        self.last_eval = float("nan")

    def scalars(self, step: int, values: dict[str, float | torch.Tensor]) -> None:
        """Write scalars: numbers or one-element tensors (read with ``item()``, graph or not)."""
        numbers = {
            name: value.item() if isinstance(value, torch.Tensor) else float(value)
            for name, value in values.items()
        }
        for name, number in numbers.items():
            self.writer.add_scalar(name, number, step)
        if self._track is not None:
            self._track.add(step, numbers)

    def _checkpointed(self, step: int) -> None:
        """After a checkpoint at ``step``: its events on disk, then W&B's rows up to it."""
        self.writer.flush()
        self._track.checkpointed(step)

    def episode(self, step: int, raw_return: float, length: int) -> None:
        """Log a finished training episode's raw return and length."""
        self.last_return = raw_return
        self.scalars(step, {"charts/episodic_return": raw_return, "charts/episodic_length": length})

    def sps(self, step: int) -> float:
        """Log and return the environment steps per second since the run (or resume) started."""
        t0, s0 = self._sps_start
        sps = (step - s0) / max(time.perf_counter() - t0, 1e-9)
        self.scalars(step, {"charts/SPS": sps})
        self.progress.set_postfix(
            sps=f"{sps:.0f}",
            ret=f"{self.last_return:.1f}",
            eval=f"{self.last_eval:.1f}",
            refresh=False,
        )
        return sps

    def evaluation(self, step: int, returns: np.ndarray) -> None:
        """Log an evaluation's mean and standard deviation of returns, and print them."""
        self.last_eval = float(returns.mean())
        self.scalars(step, {"eval/return": returns.mean(), "eval/return_std": returns.std()})
        self.progress.write(
            f"step {step}: evaluation return {returns.mean():.1f} +- {returns.std():.1f}"
        )

    def close(self) -> None:
        """Close the progress bar, flush the TensorBoard logs and end the tracked run."""
        self.progress.close()
        self.writer.close()
        if self._track is not None:
            self._track.finish()


def finish(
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
    """Write the run's outputs (``model.pt``, trajectories, ``summary.json``) and say where.

    Args:
        args: The run's arguments.
        script: The script's name, recorded as the algorithm.
        folder: The run folder.
        policy: The trained policy.
        result: The final evaluation.
        encoder: How :func:`~terl_wrappers.rl.load_policy` rebuilds ``policy.encoder``.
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
