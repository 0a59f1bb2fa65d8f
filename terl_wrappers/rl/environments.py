"""The environments a run acts in: the training and evaluation envs with their action
normalizer, the reset seed of every training episode, and videos of training episodes."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from terl_wrappers.envs import make_env
from terl_wrappers.rl.args import SACArgs
from terl_wrappers.rl.run_folder import RunFolder
from terl_wrappers.spaces import ActionNormalizer


def make_envs(args: SACArgs) -> tuple[gym.Env[Any, Any], gym.Env[Any, Any], ActionNormalizer]:
    """The training env, a separate evaluation env, and the action normalizer of ``args.env_id``.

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


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of training episode ``episode`` of a run seeded ``seed``.

    Every episode is reset with its own seed, so a run resumed at an episode boundary replays
    exactly what the uninterrupted run would have seen.
    """
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])
