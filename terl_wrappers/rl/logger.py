"""A run's logs: TensorBoard scalars, the progress bar and steps per second (and W&B's rows
under ``--track``)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch
from tqdm import tqdm

from terl_wrappers.rl.args import SACArgs
from terl_wrappers.rl.run_folder import RunFolder
from terl_wrappers.rl.tracking import Tracking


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
