"""SB3's SAC with and without ``TrajectoryEntropyWrapper``: the wrapper path of the study.

The toolkit's headline is an algorithm-agnostic wrapper: the agent sees only a shaped reward and
the wrapper trains its own encoder and action predictor, with no access to the policy. This script
trains SB3's SAC with its default settings on one task, either on the plain env (``--no-terl``) or
on ``TrajectoryEntropyWrapper(env, alpha=...)`` (with ``--target-bits``, alpha is held by dual
ascent instead), and writes a run folder that the ``terl`` analysis commands read like the
CleanRL scripts' ones:

- ``model.pt``: SB3's actor converted into the project's policy format (its deterministic action
  ``tanh(mu(s))`` is exact; stochastic actions differ, since SB3 clips the log std where the
  project's actor squashes it);
- ``sac.zip``: the SB3 model itself;
- ``terl_model.pt`` (with TERL): the wrapper's final encoder and predictor, which
  ``terl predictability`` scores the run's own bits with;
- ``eval_trajectories.npz`` and ``summary.json`` of the final evaluation;
- TensorBoard ``eval/return`` every ``--eval-every`` steps, SB3's own logs next to it.

It takes the flags ``terl sweep`` passes (``--env-id``, ``--seed``, ``--output-dir``,
``--run-name``, ``--resume``, ``--torch-threads``, ``--no-progress``), so a sweep file with
``scripts_dir = "examples"`` runs it. ``--resume`` continues from the last checkpoint (SB3
model, replay buffer and TERL model): nothing trained is lost, but the continuation is not
bit-identical to an uninterrupted run (SB3 does not save its random generators).

    python examples/sb3_study.py --total-timesteps 20000                  # SB3 SAC + TERL
    python examples/sb3_study.py --no-terl --total-timesteps 20000        # SB3 SAC alone
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import tyro
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from torch.utils.tensorboard import SummaryWriter

from terl_wrappers import TrajectoryEntropyWrapper, make_env
from terl_wrappers.rl import (
    EVAL_SEED,
    Policy,
    SquashedGaussianActor,
    evaluate,
    save_policy,
    write_summary,
)
from terl_wrappers.rl.args import check_run_name
from terl_wrappers.spaces import ActionNormalizer

CHECKPOINT_DIR = "sb3_checkpoint"


@dataclass
class Args:
    """SB3's SAC (its defaults) on a task, with or without TERL's reward wrapper."""

    env_id: str = "dm_control/walker-walk-v0"
    """the task"""
    seed: int = 1
    """seed of SB3, the wrapper's model and the env"""
    total_timesteps: int = 20_000
    """environment steps to train for"""
    max_episode_steps: int | None = None
    """override the task's episode length (for quick tests); None keeps the task's own"""
    terl: bool = True
    """wrap the training env with TrajectoryEntropyWrapper (--no-terl: plain SB3 SAC)"""
    alpha: float = 1e-2
    """the wrapper's weight of log q (with --target-bits, its starting value)"""
    target_bits: float | None = None
    """hold this many bits per step by dual ascent on alpha (None: alpha stays fixed)"""
    terl_learning_starts: int = 1_000
    """transitions the wrapper collects before it trains its model"""
    bonus_before_first_update: bool = False
    """pay the wrapper's bonus from the first step, not only after its model's first update (the
    first walker study's SB3 arm ran so: the wrapper had no warm-up then)"""
    eval_every: int = 10_000
    """evaluate the deterministic policy every this many steps"""
    eval_episodes: int = 10
    """episodes per evaluation"""
    checkpoint_every: int = 10_000
    """write a resumable checkpoint every this many steps"""
    resume: bool = False
    """continue output_dir/run_name from its checkpoint"""
    output_dir: str = "runs"
    """folder of the run folders"""
    run_name: str | None = None
    """the run's folder in output_dir (no '/'); default <task>__sb3_sac[_terl]__seed<seed>"""
    torch_threads: int = 1
    """torch CPU threads (0: torch's default)"""
    progress: bool = True
    """show SB3's progress bar"""

    @property
    def algorithm(self) -> str:
        """The method's name in run folders and summaries: sb3_sac_terl or sb3_sac."""
        return "sb3_sac_terl" if self.terl else "sb3_sac"

    def validate(self) -> None:
        """Raise ValueError for settings that cannot work, before anything starts."""
        for name in ("total_timesteps", "eval_every", "eval_episodes", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be positive")
        if self.seed < 0:
            raise ValueError("--seed must be >= 0")
        check_run_name(self.run_name)


def episode_limit(args: Args) -> dict[str, int]:
    """make_env's keyword for --max-episode-steps (none: the task's own length)."""
    return {"max_episode_steps": args.max_episode_steps} if args.max_episode_steps else {}


def policy_from_sb3(model: SAC) -> Policy:
    """The project's :class:`Policy` with SB3's actor weights (``[256, 256]`` ReLU MLP)."""
    sb3 = model.actor
    linears = [m for m in sb3.latent_pi if isinstance(m, torch.nn.Linear)]
    action_dim = sb3.mu.out_features
    actor = SquashedGaussianActor(linears[0].in_features, action_dim, linears[0].out_features)
    ours = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
    if [m.weight.shape for m in ours[:-1]] != [m.weight.shape for m in linears]:
        raise ValueError("SB3's actor is not a two-hidden-layer MLP of equal widths")
    with torch.no_grad():
        for mine, theirs in zip(ours[:-1], linears, strict=True):
            mine.weight.copy_(theirs.weight)
            mine.bias.copy_(theirs.bias)
        # Our head outputs [mean, log std] stacked: SB3's mu and log_std layers.
        ours[-1].weight.copy_(torch.cat([sb3.mu.weight, sb3.log_std.weight]))
        ours[-1].bias.copy_(torch.cat([sb3.mu.bias, sb3.log_std.bias]))
    return Policy(actor.cpu().eval())


class EvaluateAndCheckpoint(BaseCallback):
    """Evaluates the deterministic policy and writes checkpoints on a fixed step schedule."""

    def __init__(self, args: Args, folder: Path, terl: TrajectoryEntropyWrapper | None) -> None:
        super().__init__()
        self.args, self.folder, self.terl = args, folder, terl
        self.eval_env = make_env(args.env_id, **episode_limit(args))
        self.action_normalizer = ActionNormalizer(self.eval_env.action_space)
        self.writer = SummaryWriter(str(folder))
        self.result = None

    def evaluate(self) -> None:
        self.result = evaluate(
            policy_from_sb3(self.model),
            self.eval_env,
            self.action_normalizer,
            self.args.eval_episodes,
            seed=EVAL_SEED,
        )
        step = self.model.num_timesteps
        self.writer.add_scalar("eval/return", self.result.mean_return, step)
        if self.terl is not None:
            self.writer.add_scalar("terl/alpha", self.terl.alpha, step)
        self.writer.flush()
        print(f"step {step}: evaluation return {self.result.mean_return:.1f}", flush=True)

    def checkpoint(self) -> None:
        path = self.folder / CHECKPOINT_DIR
        path.mkdir(exist_ok=True)
        self.model.save(path / "sac.zip")
        self.model.save_replay_buffer(path / "replay.pkl")
        if self.terl is not None:
            self.terl.save(path / "terl_model.pt")
        (path / "step.json").write_text(json.dumps({"step": self.model.num_timesteps}))

    def _on_step(self) -> bool:
        step = self.model.num_timesteps
        if step % self.args.eval_every == 0 or step == self.args.total_timesteps:
            self.evaluate()
        if step % self.args.checkpoint_every == 0 and step < self.args.total_timesteps:
            self.checkpoint()
        return True


def main(args: Args) -> dict[str, Any]:
    args.validate()
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    task = args.env_id.split("/")[-1].removesuffix("-v0")
    folder = Path(args.output_dir) / (args.run_name or f"{task}__{args.algorithm}__seed{args.seed}")
    saved = folder / CHECKPOINT_DIR / "sac.zip"
    if args.resume and not saved.is_file():
        raise FileNotFoundError(f"--resume: no checkpoint at {saved}")
    if not args.resume and (folder / "summary.json").is_file():
        raise FileExistsError(f"{folder} holds a finished run; pass --resume or another name")
    folder.mkdir(parents=True, exist_ok=True)

    env = make_env(args.env_id, seed=args.seed, **episode_limit(args))
    terl = None
    if args.terl:
        terl = TrajectoryEntropyWrapper(
            env,
            alpha=args.alpha,
            target_bits=args.target_bits,
            learning_starts=args.terl_learning_starts,
            bonus_before_first_update=args.bonus_before_first_update,
            seed=args.seed,
        )
        env = terl
    if args.resume:
        model = SAC.load(saved, env=env, device="cpu")
        model.load_replay_buffer(saved.parent / "replay.pkl")
        if terl is not None:
            terl.load(saved.parent / "terl_model.pt")
    else:
        model = SAC("MlpPolicy", env, seed=args.seed, device="cpu", verbose=0)
    model.set_logger(configure(str(folder / "sb3"), ["csv", "tensorboard"]))
    callback = EvaluateAndCheckpoint(args, folder, terl)
    remaining = args.total_timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(
            remaining,
            callback=callback,
            reset_num_timesteps=False,
            progress_bar=args.progress,
        )
    if callback.result is None:
        callback.evaluate()
    result = callback.result

    model.save(folder / "sac.zip")
    policy = policy_from_sb3(model)
    save_policy(folder / "model.pt", policy, algorithm=args.algorithm, env_id=args.env_id)
    result.save(folder / "eval_trajectories.npz")
    summary = {
        "algorithm": args.algorithm,
        "env_id": args.env_id,
        "seed": args.seed,
        "steps": args.total_timesteps,
        "eval_return_mean": result.mean_return,
        "eval_return_std": float(np.std(result.returns)),
        "args": asdict(args),
    }
    if terl is not None:
        terl.save(folder / "terl_model.pt")
        summary["alpha"] = terl.alpha
        summary["terl_updates"] = terl.trainer.num_updates
    write_summary(folder / "summary.json", summary)
    print(
        f"{args.algorithm} on {args.env_id}: final evaluation return {result.mean_return:.1f} "
        f"over {args.eval_episodes} episodes; run folder {folder}"
    )
    return summary


if __name__ == "__main__":
    main(tyro.cli(Args))
