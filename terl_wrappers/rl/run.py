"""The run folder, its TensorBoard writer and progress bar, shared by the scripts."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from terl_wrappers.rl.args import SACArgs


class RunFolder:
    """``output_dir/run_name/`` and the files a run writes there.

    * ``events.out.tfevents.*``: TensorBoard logs;
    * ``checkpoint.pt``: everything ``--resume`` needs, rewritten atomically;
    * ``model.pt``: the final policy (read by :func:`terl_wrappers.rl.load_policy`);
    * ``eval_trajectories.npz``: the final evaluation's states, actions and rewards;
    * ``summary.json``: the final numbers.

    Raises:
        FileExistsError: If the folder holds a run and ``resume`` is not set.
        FileNotFoundError: If ``resume`` is set and there is no checkpoint.

    Attributes:
        path: The run's folder.
        checkpoint: ``path / "checkpoint.pt"``.
        model: ``path / "model.pt"``.
        trajectories: ``path / "eval_trajectories.npz"``.
        summary: ``path / "summary.json"``.
    """

    def __init__(self, args: SACArgs, script: str) -> None:
        self.path = Path(args.output_dir) / (args.run_name or args.default_run_name(script))
        self.checkpoint = self.path / "checkpoint.pt"
        self.model = self.path / "model.pt"
        self.trajectories = self.path / "eval_trajectories.npz"
        self.summary = self.path / "summary.json"
        if args.resume and not self.checkpoint.is_file():
            raise FileNotFoundError(
                f"--resume: no checkpoint at {self.checkpoint}; run without --resume to start"
            )
        if not args.resume and self.path.is_dir() and any(self.path.iterdir()):
            raise FileExistsError(
                f"{self.path} already holds a run: pass --resume to continue it, or choose "
                "another --run-name / --output-dir"
            )
        self.path.mkdir(parents=True, exist_ok=True)


def setup_torch(args: SACArgs) -> torch.device:
    """Seed torch, set its CPU threads and matmul precision, flush denormals; return the device.

    ``--device auto`` picks CUDA when available. Denormal floats (tiny Adam moments and
    activations) make CPU arithmetic several times slower; flushing them to zero costs nothing
    measurable in learning.
    """
    torch.manual_seed(args.seed)
    torch.set_flush_denormal(True)
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    if args.fast_matmul:
        torch.backends.mkldnn.matmul.fp32_precision = "bf16"
        torch.backends.cuda.matmul.fp32_precision = "tf32"
    if args.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {args.device}: CUDA is not available here")
    return device


class RunLogger:
    """TensorBoard scalars, the progress bar and steps per second.

    On resume, events from the interrupted run past the checkpoint's step are purged, so the
    logs read as one uninterrupted run.

    Attributes:
        writer: The TensorBoard ``SummaryWriter`` of the run's folder.
        progress: The tqdm progress bar over environment steps.
        last_return: Raw return of the last finished training episode (NaN before the first).
        last_eval: Mean return of the last evaluation (NaN before the first).
    """

    def __init__(self, folder: RunFolder, args: SACArgs, start_step: int, resumed: bool) -> None:
        self.writer = SummaryWriter(
            str(folder.path), purge_step=start_step + 1 if resumed else None
        )
        if not resumed:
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

    def scalars(self, step: int, values: dict[str, Any]) -> None:
        """Write scalars: numbers, tensors, or callables that give one (called only here)."""
        with torch.no_grad():
            for name, value in values.items():
                self.writer.add_scalar(name, float(value() if callable(value) else value), step)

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
        """Close the progress bar and flush the TensorBoard logs."""
        self.progress.close()
        self.writer.close()
