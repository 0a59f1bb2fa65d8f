"""Command-line arguments every SAC-based script shares (parsed by tyro)."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from dataclasses import dataclass
from typing import Any, ClassVar


def check_run_name(run_name: str | None) -> None:
    """Refuse a ``--run-name`` that is not one folder name inside ``--output-dir``.

    ``None`` is the script's default name. Anything with a path separator (``../x``, ``/abs``,
    ``a/b``), ``.``, ``..`` or an empty name would put the run's files elsewhere than
    ``output_dir/run_name/`` (or in ``output_dir`` itself), where a sweep and the analysis
    tools neither look nor expect to write.

    Raises:
        ValueError: If ``run_name`` is not such a name.
    """
    if run_name is None:
        return
    separator = any(sep in run_name for sep in ("/", "\\", "\0"))  # "\\": Windows' too
    if not run_name.strip() or run_name in (".", "..") or separator:
        raise ValueError(
            f"--run-name {run_name!r}: a run's name is one folder name inside --output-dir, "
            "without '/' or '\\' and not empty, '.' or '..'; put the folder's parents into "
            "--output-dir instead (e.g. --output-dir runs/mine --run-name walker-1)"
        )


@dataclass
class SACArgs:
    """SAC as the TERL paper configures it (its hyperparameter table); the run's plumbing."""

    env_id: str = "dm_control/walker-walk-v0"
    """the task: dm_control/<domain>-<task>-v0, terl/H1Walk-v0, or any Box-action Gymnasium id"""
    seed: int = 1
    """seed of the run (networks, replay sampling, exploration and every episode's reset)"""
    total_timesteps: int = 20_000
    """environment steps to train for (the paper: 1_000_000; the default is a quick demo)"""
    max_episode_steps: int | None = None
    """override the task's episode length (e.g. for quick tests); None keeps the task's own"""

    buffer_size: int = 1_000_000
    """replay buffer capacity"""
    batch_size: int = 256
    """transitions per gradient update"""
    gamma: float = 0.99
    """discount factor"""
    tau: float = 0.01
    """target-critic EMA rate"""
    learning_starts: int = 5_000
    """uniformly random actions before this step; updates start here (one per env step)"""
    policy_lr: float = 1e-4
    """actor learning rate (Adam)"""
    q_lr: float = 1e-4
    """critic learning rate (Adam)"""
    temperature_lr: float = 1e-4
    """learning rate of the SAC temperature (the paper's beta)"""
    init_temperature: float = 0.1
    """initial SAC temperature"""
    autotune_temperature: bool = True
    """learn the temperature to hold the target entropy -|A|; else keep init_temperature"""
    policy_frequency: int = 2
    """update the actor (and temperature) every this many steps"""
    target_network_frequency: int = 2
    """update the target critics every this many steps"""
    hidden_dim: int = 256
    """width of the actor's and critics' two hidden layers: 256 as in LZ-SAC's code and CleanRL;
    the paper's base SAC code (pytorch_sac) uses 1024, about 10x the arithmetic on a CPU"""
    actor_log_std_min: float = -10.0
    """lower bound of the actor's log standard deviation"""
    actor_log_std_max: float = 2.0
    """upper bound of the actor's log standard deviation"""

    eval_every: int = 10_000
    """evaluate the deterministic policy every this many steps (the paper: 20_000)"""
    eval_episodes: int = 10
    """episodes per evaluation"""
    checkpoint_every: int = 10_000
    """write a resumable checkpoint at the first episode end after every this many steps"""
    resume: bool = False
    """continue the run in output_dir/run_name from its checkpoint"""
    output_dir: str = "runs"
    """folder that holds one subfolder per run"""
    run_name: str | None = None
    """the run's folder in output_dir (one name, no '/'); default: <task>__<script>__seed<seed>"""
    device: str = "cpu"
    """torch device: cpu, cuda, cuda:1, ... (auto picks cuda when available)"""
    torch_threads: int = 1
    """torch CPU threads; 0 keeps torch's default (one per core). One by default: a seeded run then
    learns the same on every machine (the thread count changes the order of torch's sums), and
    it does not stall when other work takes a core (benchmarks/results/threads.md)"""
    log_every: int = 1_000
    """write losses and SPS to TensorBoard every this many steps"""
    progress: bool = True
    """show a progress bar"""
    capture_video: bool = False
    """record training episodes of the training env as MP4 into the run folder's videos/"""
    capture_video_every: int = 50
    """with --capture-video, record training episodes 0, N, 2N, ... (N = this)"""
    track: bool = False
    """send the TensorBoard scalars and these arguments to Weights & Biases (the track extra):
    each step's scalars once a checkpoint at or after it is written, the rest at the end, so
    that after kills and --resume W&B holds each TensorBoard (tag, step) once, with its value;
    WANDB_MODE=offline keeps the run on disk, in wandb/ beside the run folders"""
    wandb_project_name: str = "terl-wrappers"
    """Weights & Biases project of --track"""
    wandb_entity: str | None = None
    """Weights & Biases team or user of --track; None: the logged-in user's default"""

    RESUMABLE: ClassVar[frozenset[str]] = frozenset(
        {
            "total_timesteps",
            "eval_every",
            "checkpoint_every",
            "log_every",
            "progress",
            "capture_video",
            "capture_video_every",
            "track",
            "wandb_project_name",
            "wandb_entity",
            "torch_threads",
            "device",
            "resume",
            "output_dir",
            "run_name",
        }
    )
    """Fields ``--resume`` may change: how long, where and how visibly the run goes on, not
    what it learns (every other field must match the checkpoint's)."""

    def validate(self) -> None:
        """Raise ValueError for settings that cannot work.

        Raises:
            ValueError: For a setting out of its range, or a ``--run-name`` that is not one
                folder name (see :func:`check_run_name`).
            ModuleNotFoundError: For ``--track`` without Weights & Biases installed.
        """
        positive = (
            "total_timesteps",
            "buffer_size",
            "batch_size",
            "policy_frequency",
            "target_network_frequency",
            "eval_every",
            "eval_episodes",
            "checkpoint_every",
            "log_every",
            "hidden_dim",
            "capture_video_every",
        )
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be positive")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")
        if not 0 <= self.gamma <= 1:  # NaN fails too
            raise ValueError(f"--gamma must be in [0, 1], got {self.gamma}")
        if not (math.isfinite(self.init_temperature) and self.init_temperature > 0):
            raise ValueError(
                f"--init-temperature must be finite and > 0, got {self.init_temperature}"
            )
        if self.learning_starts < self.batch_size:
            raise ValueError("--learning-starts must be at least --batch-size")
        if not 0 < self.tau <= 1:
            raise ValueError("--tau must be in (0, 1]")
        if self.torch_threads < 0:
            raise ValueError(
                f"--torch-threads must be >= 0 (0: torch's default), got {self.torch_threads}"
            )
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise ValueError("--max-episode-steps must be positive")
        check_run_name(self.run_name)
        # Found before the run starts, not after minutes of set-up.
        if self.track and importlib.util.find_spec("wandb") is None:
            raise ModuleNotFoundError(
                "--track syncs to Weights & Biases, which is not installed: "
                "pip install 'terl-wrappers[track]' (or pip install wandb)"
            )

    def default_run_name(self, script: str) -> str:
        """``<task>__<script>__seed<seed>``, e.g. ``walker-walk__sac_terl__seed1``."""
        task = self.env_id.split("/")[-1].removesuffix("-v0")
        return f"{task}__{script}__seed{self.seed}"

    def resume_conflicts(self, stored: dict[str, Any]) -> list[str]:
        """The settings that differ from a checkpoint's ``stored`` arguments outside
        :attr:`RESUMABLE`, each as ``--flag stored -> given``.

        Fields that ``stored`` lacks or no longer exist (a checkpoint of an older version) are
        not compared.
        """
        return [
            f"--{name.replace('_', '-')} {stored[name]} -> {value}"
            for name, value in dataclasses.asdict(self).items()
            if name not in self.RESUMABLE and name in stored and stored[name] != value
        ]
