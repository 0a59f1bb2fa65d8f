"""Stable-Baselines3 adapter: TERL-shaped rewards for SB3 agents, both returns in SB3's logs.

Two ways in (``pip install terl-wrappers[sb3]``):

- Per sub-environment models, nothing new: ``make_vec_env(env_id, n_envs,
  wrapper_class=TrajectoryEntropyWrapper, wrapper_kwargs={"alpha": 1e-5})``.
- One shared model with batched scoring: ``TerlVecEnvWrapper(make_vec_env(env_id, n_envs))``.

Which return does SB3 show? ``make_vec_env`` puts its ``Monitor`` *inside* the TERL wrapper, so
``monitor.csv`` and ``rollout/ep_rew_mean`` are the **raw** return. Pass :class:`TerlCallback` to
``learn()`` and the logger also gets ``terl/ep_shaped_return_mean`` (the return the agent
optimizes), ``terl/ep_raw_return_mean`` and ``terl/ep_bits_per_step_mean``.

:class:`TerlReplayBuffer` recomputes ``r* = r + alpha * log q`` at sampling time with the current
model, as the paper does, instead of replaying the bonus of the model that collected the step.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn
from stable_baselines3.common.vec_env.vec_normalize import VecNormalize

from terl_wrappers.online_trainer import TerlConfig
from terl_wrappers.scoring import (
    BatchScorer,
    EpisodeKey,
    InfoKey,
    ScorerControls,
    row_entries,
    warn_if_normalized,
)

__all__ = [
    "TerlCallback",
    "TerlReplayBuffer",
    "TerlVecEnvWrapper",
    "find_terl_vec_env",
    "make_terl_vec_env",
]


class TerlVecEnvWrapper(ScorerControls, VecEnvWrapper):
    """TERL for an SB3 ``VecEnv``: one shared model, one batched forward per step.

    SB3 vector envs reset a finished sub-environment at once and keep the final observation in
    ``infos[i]["terminal_observation"]``; the last transition of an episode is scored with it. Each
    ``infos[i]`` gets the single-env wrapper's entries (:class:`~terl_wrappers.scoring.InfoKey`)
    as Python values: ``terl_raw_reward``, ``terl_log_q``, ``terl_bonus``, ``terl_bits``,
    ``terl_alpha``, ``terl_bonus_on``, ``terl_skipped`` and, when the episode ends,
    ``terl_episode`` (``raw_return``, ``shaped_return``, ``bits_per_step``, ``length``).
    Rewards are float32, as SB3 vector envs return them.

    Args:
        venv: The SB3 vector env (e.g. from ``make_vec_env``); Box actions.
        config: The settings (default: :class:`~terl_wrappers.online_trainer.TerlConfig`'s).
        **settings: Fields of :class:`~terl_wrappers.online_trainer.TerlConfig` by name,
            replacing ``config``'s, as :class:`~terl_wrappers.TrajectoryEntropyVectorWrapper`
            takes them (``alpha``, ``learning_starts``, ``train_every`` in vector steps,
            ``batch_size``, ``observation_keys``, ``seed``, ...).

    Raises:
        TypeError: If the action space is not a Box, the observations cannot be flattened, or a
            setting's name is unknown.
        ValueError: If alpha or another setting is out of range.

    Attributes:
        config: The settings it was built with (its ``alpha`` is the starting value).
        trainer: The shared :class:`~terl_wrappers.OnlineEntropyTrainer`.
        last_episode_starts: For the last step, which sub-environments it began an episode in
            (scored with the zero previous action); ``None`` before the first step.
            :class:`TerlReplayBuffer` reads it, since a ``reset()`` (SB3 calls one at the start
            of ``learn()``) starts episodes that no ``done`` announced.
    """

    def __init__(self, venv: VecEnv, config: TerlConfig | None = None, **settings: Any) -> None:
        super().__init__(venv)
        self.config = TerlConfig.with_settings(config, **settings)
        self._scorer = BatchScorer(
            venv.observation_space, venv.action_space, self.config, venv.num_envs
        )
        warn_if_normalized(venv, extra=(VecNormalize,))
        self._actions: np.ndarray | None = None
        self.last_episode_starts: np.ndarray | None = None

    def reset(self) -> VecEnvObs:
        """Reset all sub-environments and start new action histories."""
        obs = self.venv.reset()
        self._scorer.begin(self._scorer.flatten.batch(obs, self.num_envs))
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Remember the actions and pass them on."""
        self._actions = np.asarray(actions)
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Score the step; rewards become ``r + alpha * log q``."""
        scorer = self._scorer
        if not scorer.started or self._actions is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        obs, rewards, dones, infos = self.venv.step_wait()
        continue_flat = scorer.flatten.batch(obs, self.num_envs)
        next_flat = continue_flat
        done_rows = np.flatnonzero(dones)
        if done_rows.size:
            next_flat = continue_flat.copy()
            for i in done_rows:
                next_flat[i] = scorer.flatten(infos[i]["terminal_observation"])
        raw = np.asarray(rewards, dtype=np.float64)
        self.last_episode_starts = scorer.at_episode_start
        shaped, entries = scorer.step(scorer.normalize.batch(self._actions), next_flat, raw)
        for i, info in enumerate(infos):
            info.update(row_entries(entries, i))
        if done_rows.size:
            episodes = scorer.episode_entries()
            for i in done_rows:
                infos[i][InfoKey.EPISODE] = row_entries(episodes, i)
            scorer.begin(continue_flat, np.asarray(dones, dtype=bool))
        return obs, shaped.astype(np.float32), dones, infos


def find_terl_vec_env(venv: VecEnv) -> TerlVecEnvWrapper | None:
    """The :class:`TerlVecEnvWrapper` in a chain of SB3 ``VecEnvWrapper``s, if there is one."""
    while True:
        if isinstance(venv, TerlVecEnvWrapper):
            return venv
        if not isinstance(venv, VecEnvWrapper):
            return None
        venv = venv.venv


class TerlReplayBuffer(ReplayBuffer):
    """An SB3 replay buffer whose sampled rewards are ``r + alpha * log q`` of the current model.

    It stores the raw reward (``info["terl_raw_reward"]``), the previous action and whether the
    step began an episode (as the attached wrapper scored it, so also after the ``reset()`` with
    which SB3 starts a later ``learn()`` or one on a loaded buffer), and recomputes the bonus of
    every sampled batch with
    :meth:`TerlVecEnvWrapper.relabel_bonus` (the paper recomputes ``r*`` at update time). Use it
    with ``replay_buffer_class=TerlReplayBuffer`` and pass :class:`TerlCallback` to ``learn()``,
    which connects the buffer to the env's :class:`TerlVecEnvWrapper` (or call :meth:`attach`).

    Box observations only (SB3's ``ReplayBuffer``); ``optimize_memory_usage`` is not supported.
    The observations TERL scored must be the stored ones: no ``VecNormalize`` between the agent
    and the TERL wrapper.

    Args:
        buffer_size: Transitions per sub-environment.
        observation_space: The observation space.
        action_space: The action space.
        device: Torch device of the samples.
        n_envs: Sub-environments.
        optimize_memory_usage: Must be False.
        handle_timeout_termination: As SB3's ``ReplayBuffer``.

    Raises:
        ValueError: If ``optimize_memory_usage`` is set.

    Attributes:
        raw_rewards: The inner env's rewards (``info["terl_raw_reward"]``), per slot and env.
        prev_actions: The sub-env's action stored before each one; zero where
            ``episode_starts`` is set (the predictor then reads the zero start action).
        episode_starts: Whether each stored transition is the first of its episode.
        terl: The attached TERL vector env wrapper, or ``None`` before :meth:`attach`.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: gym.spaces.Space,
        action_space: gym.spaces.Space,
        device: torch.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
    ) -> None:
        if optimize_memory_usage:
            raise ValueError("TerlReplayBuffer does not support optimize_memory_usage=True")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.raw_rewards = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.prev_actions = np.zeros_like(self.actions)
        self.episode_starts = np.zeros((self.buffer_size, self.n_envs), dtype=bool)
        self._last_action = np.zeros((self.n_envs, self.action_dim), dtype=self.actions.dtype)
        self._starting = np.ones(self.n_envs, dtype=bool)
        self.terl: TerlVecEnvWrapper | None = None

    def attach(self, terl: TerlVecEnvWrapper) -> None:
        """Use ``terl``'s model, spaces and alpha to relabel sampled batches."""
        self.terl = terl

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store a step of all sub-environments with its raw reward and previous action."""
        try:
            raw = [info[InfoKey.RAW_REWARD] for info in infos]
        except KeyError as err:
            raise KeyError(
                f"TerlReplayBuffer needs info['{InfoKey.RAW_REWARD}']: collect with a TERL-wrapped "
                "env (TerlVecEnvWrapper)"
            ) from err
        starting = self._starting
        if self.terl is not None and self.terl.last_episode_starts is not None:
            # The wrapper knows the episodes a reset() began without a done (a new learn()).
            starting = self.terl.last_episode_starts
        self.raw_rewards[self.pos] = raw
        self.prev_actions[self.pos] = self._last_action
        self.prev_actions[self.pos][starting] = 0.0
        self.episode_starts[self.pos] = starting
        self._last_action = np.asarray(action).reshape(self.n_envs, self.action_dim).copy()
        self._starting = np.asarray(done, dtype=bool).copy()
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> ReplayBufferSamples:
        if self.terl is None:
            raise RuntimeError(
                "TerlReplayBuffer is not connected to a TERL env: pass TerlCallback() to learn() "
                "or call replay_buffer.attach(terl_vec_env)"
            )
        # NumPy's global generator, as SB3's buffers use it: SB3's set_random_seed seeds it.
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # noqa: NPY002
        obs = self.observations[batch_inds, env_indices]
        next_obs = self.next_observations[batch_inds, env_indices]
        actions = self.actions[batch_inds, env_indices]
        bonus = self.terl.relabel_bonus(
            obs,
            actions,
            next_obs,
            self.prev_actions[batch_inds, env_indices],
            episode_start=self.episode_starts[batch_inds, env_indices],
            normalized_actions=True,
        )
        rewards = (self.raw_rewards[batch_inds, env_indices] + bonus).astype(np.float32)
        not_timeout = 1.0 - self.timeouts[batch_inds, env_indices]
        data = (
            self._normalize_obs(obs, env),
            actions,
            self._normalize_obs(next_obs, env),
            (self.dones[batch_inds, env_indices] * not_timeout).reshape(-1, 1),
            self._normalize_reward(rewards.reshape(-1, 1), env),
        )
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))

    def __getstate__(self) -> dict[str, Any]:
        # The env is not part of a saved buffer; attach it again after loading.
        state = self.__dict__.copy()
        state["terl"] = None
        return state


class TerlCallback(BaseCallback):
    """Logs TERL's returns next to SB3's and connects a :class:`TerlReplayBuffer` to the env.

    On each finished episode (``info["terl_episode"]``, from :class:`TerlVecEnvWrapper` or from
    ``TrajectoryEntropyWrapper`` inside ``make_vec_env``), the means over the last
    ``stats_window_size`` episodes go to the logger as ``terl/ep_raw_return_mean``,
    ``terl/ep_shaped_return_mean`` and ``terl/ep_bits_per_step_mean``; with a
    :class:`TerlVecEnvWrapper`, also ``terl/model_updates`` and ``terl/model_loss``.
    ``rollout/ep_rew_mean`` is whatever SB3's Monitor saw: with ``make_vec_env`` the raw return.

    Args:
        stats_window_size: Episodes averaged (SB3's default, 100).
        verbose: SB3's verbosity.

    Raises:
        RuntimeError: At training start, if the model uses a :class:`TerlReplayBuffer` but its
            env has no :class:`TerlVecEnvWrapper`.
    """

    def __init__(self, stats_window_size: int = 100, verbose: int = 0) -> None:
        super().__init__(verbose)
        self._episodes: deque[dict[str, float]] = deque(maxlen=stats_window_size)
        self._terl: TerlVecEnvWrapper | None = None

    def _on_training_start(self) -> None:
        self._terl = find_terl_vec_env(self.training_env)
        buffer = getattr(self.model, "replay_buffer", None)
        if isinstance(buffer, TerlReplayBuffer):
            if self._terl is None:
                raise RuntimeError(
                    "TerlReplayBuffer relabels with a TerlVecEnvWrapper's model, but the "
                    "training env has none: wrap it with TerlVecEnvWrapper"
                )
            buffer.attach(self._terl)

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        finished = [info[InfoKey.EPISODE] for info in infos if InfoKey.EPISODE in info]
        if finished:
            self._episodes.extend(finished)
            for key in (EpisodeKey.RAW_RETURN, EpisodeKey.SHAPED_RETURN, EpisodeKey.BITS_PER_STEP):
                values = [episode[key] for episode in self._episodes]
                self.logger.record(f"terl/ep_{key}_mean", float(np.mean(values)))
            if self._terl is not None:
                self.logger.record("terl/model_updates", self._terl.trainer.num_updates)
                self.logger.record("terl/model_loss", self._terl.trainer.last_loss)
        return True


def make_terl_vec_env(
    env_fn: Callable[[], gym.Env[Any, Any]],
    n_envs: int = 1,
    *,
    seed: int | None = None,
    vec_env_cls: type[VecEnv] | None = None,
    monitor_dir: str | None = None,
    **terl_settings: Any,
) -> VecEnv:
    """SB3's ``make_vec_env`` with one ``TrajectoryEntropyWrapper`` per sub-environment, each
    with its own seed: ``seed + rank``, as SB3 seeds the environments themselves.

    ``make_vec_env(..., wrapper_class=TrajectoryEntropyWrapper, wrapper_kwargs={"seed": s})``
    gives every sub-environment's model the same seed (SB3 passes the same keywords to each).
    The stack per sub-environment is SB3's: the env, ``Monitor`` (so ``rollout/ep_rew_mean`` is
    the raw return), then the TERL wrapper. For one model shared by all sub-environments use
    :class:`TerlVecEnvWrapper` instead.

    Args:
        env_fn: Builds one environment (called once per sub-environment, in its process).
        n_envs: Sub-environments.
        seed: Seeds the sub-environments (at their first reset) and their action spaces, and
            each TERL model with ``seed + rank``; ``None`` leaves all unseeded.
        vec_env_cls: ``DummyVecEnv`` (the default) or ``SubprocVecEnv``.
        monitor_dir: Where ``Monitor`` writes its CSV files (``None``: nowhere).
        **terl_settings: Other fields of :class:`~terl_wrappers.online_trainer.TerlConfig`.

    Raises:
        ValueError: If ``n_envs`` is not positive.

    Example:
        >>> import gymnasium as gym
        >>> venv = make_terl_vec_env(lambda: gym.make("Pendulum-v1"), n_envs=2, seed=3)
        >>> [env.config.seed for env in venv.envs]
        [3, 4]
    """
    import os

    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from terl_wrappers.wrappers.trajectory_entropy import TrajectoryEntropyWrapper

    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive int, got {n_envs!r}")

    def builder(rank: int) -> Callable[[], gym.Env[Any, Any]]:
        def build() -> gym.Env[Any, Any]:
            env = env_fn()
            if seed is not None:
                env.action_space.seed(seed + rank)
            path = None if monitor_dir is None else os.path.join(monitor_dir, str(rank))
            if path is not None:
                os.makedirs(monitor_dir, exist_ok=True)
            env = Monitor(env, filename=path)
            rank_seed = None if seed is None else seed + rank
            return TrajectoryEntropyWrapper(env, seed=rank_seed, **terl_settings)

        return build

    venv = (vec_env_cls or DummyVecEnv)([builder(rank) for rank in range(n_envs)])
    if seed is not None:
        venv.seed(seed)
    return venv
