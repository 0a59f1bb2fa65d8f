"""TERL for vector environments: one shared model, batched scoring, pooled training.

:class:`TrajectoryEntropyVectorWrapper` is the :class:`gymnasium.vector.VectorWrapper`;
:class:`BatchedTrajectoryEntropy` is the per-sub-environment bookkeeping and batched scoring it
shares with the Stable-Baselines3 adapter (:mod:`terl_wrappers.integrations.sb3`). Per
sub-environment the semantics are the single-env wrapper's
(:class:`~terl_wrappers.TrajectoryEntropyWrapper`): zero previous action at the start of an
episode, no transition across an episode boundary, non-finite steps skipped with the same
reasons.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper

from terl_wrappers.entropy_model import LOG_2, TrajectoryEntropyModel
from terl_wrappers.online_trainer import OnlineEntropyTrainer, TerlConfig
from terl_wrappers.relabel import relabel_bonus
from terl_wrappers.spaces import ActionNormalizer, ObservationFlattener
from terl_wrappers.wrappers.trajectory_entropy import (
    INFO_ALPHA,
    INFO_BITS,
    INFO_BONUS,
    INFO_BONUS_ON,
    INFO_EPISODE,
    INFO_LOG_Q,
    INFO_RAW_REWARD,
    INFO_SKIPPED,
    SKIP_ACTION,
    SKIP_LOG_Q,
    SKIP_OBS_AFTER,
    SKIP_OBS_BEFORE,
    SKIP_REWARD,
    check_action_shape,
    make_trainer,
    warn_if_normalized,
)

#: :data:`~terl_wrappers.wrappers.trajectory_entropy.INFO_SKIPPED` reason of a NEXT_STEP reset
#: step: the sub-environment reset and ignored its action.
SKIP_AUTORESET = "autoreset step: the sub-environment reset and ignored the action"


@dataclass(frozen=True)
class BatchScores:
    """What one vector step gave each sub-environment (arrays of length ``num_envs``).

    Attributes:
        log_q: ``log q`` in nats, NaN where skipped.
        bonus: ``alpha * log q``, 0.0 where skipped.
        bits: ``-log2 q``, NaN where skipped.
        skipped: ``None`` or the reason the step was neither scored nor trained on (object array).
        alpha: The weight alpha.
        bonus_on: Whether the bonus was paid (not before the model's first update, unless
            ``bonus_before_first_update``).
    """

    log_q: np.ndarray
    bonus: np.ndarray
    bits: np.ndarray
    skipped: np.ndarray
    alpha: float
    bonus_on: bool


class BatchedTrajectoryEntropy:
    """Per-sub-environment TERL state with one batched forward and one pooled update per step.

    Holds, for each of ``num_envs`` rows, the flat observation the next step starts from, its
    cached latent ``z``, the previous normalized action and the episode's sums. :meth:`step`
    scores all rows with one encoder pass (the new observations plus any stale cached rows) and
    one predictor pass, stores the scorable rows' transitions in the shared trainer (at most one
    round of updates per step), and advances the rows that stepped. The caller decides, from its
    autoreset convention, which rows stepped and when a row starts a new episode
    (:meth:`begin`). The bonus weight is the trainer's ``alpha``.

    Args:
        trainer: The shared model, its replay and alpha.
        flattener: Flattens one or a batch of observations.
        normalizer: Maps actions onto ``[-1, 1]``.
        num_envs: Rows.
    """

    def __init__(
        self,
        trainer: OnlineEntropyTrainer,
        flattener: ObservationFlattener,
        normalizer: ActionNormalizer,
        num_envs: int,
    ) -> None:
        self.trainer = trainer
        self.flatten = flattener
        self.normalize = normalizer
        self.num_envs = num_envs
        self.frozen = False
        n, obs_dim, act_dim = num_envs, flattener.dim, normalizer.dim
        self._flat_obs = np.zeros((n, obs_dim), dtype=np.float32)
        self._obs_ok = np.zeros(n, dtype=bool)
        self._z = np.zeros((n, trainer.model_config.latent_dim), dtype=np.float32)
        self._z_ok = np.zeros(n, dtype=bool)
        self._prev_action = np.zeros((n, act_dim), dtype=np.float32)
        self._raw_return = np.zeros(n)
        self._shaped_return = np.zeros(n)
        self._bits_sum = np.zeros(n)
        self._scored = np.zeros(n, dtype=np.int64)
        self._length = np.zeros(n, dtype=np.int64)
        self.started = False

    def begin(self, flat_obs: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Start new episodes in ``rows`` (a boolean mask; all rows if ``None``).

        Args:
            flat_obs: Flat first observations, ``(num_envs, obs_dim)``; only ``rows`` are read.
            rows: Which rows start an episode.
        """
        rows = slice(None) if rows is None else rows
        self._flat_obs[rows] = flat_obs[rows]
        self._obs_ok[rows] = np.isfinite(flat_obs[rows]).all(axis=1)
        self._z_ok[rows] = False
        self._prev_action[rows] = 0.0
        for sums in (self._raw_return, self._shaped_return, self._bits_sum):
            sums[rows] = 0.0
        self._scored[rows] = 0
        self._length[rows] = 0
        self.started = True

    @property
    def at_episode_start(self) -> np.ndarray:
        """Boolean mask of the rows whose next step is the first of its episode (scored with the
        zero previous action)."""
        return self._length == 0

    def invalidate_latents(self) -> None:
        """Forget the cached ``z`` (after the weights changed outside :meth:`step`)."""
        self._z_ok[:] = False

    def step(
        self,
        action: np.ndarray,
        next_flat: np.ndarray,
        raw_reward: np.ndarray,
        stepped: np.ndarray | None = None,
    ) -> BatchScores:
        """Score and (unless frozen) store one vector step's transitions.

        Args:
            action: Normalized actions, ``(num_envs, action_dim)``.
            next_flat: Flat observations after the step, ``(num_envs, obs_dim)``; for a row
                whose episode ended, its final observation (not the reset one).
            raw_reward: The inner rewards, ``(num_envs,)``.
            stepped: Boolean mask of the rows whose sub-environment stepped with its action
                (default: all); the others are reported as :data:`SKIP_AUTORESET` and keep
                their state.

        Returns:
            The rows' scores.
        """
        n = self.num_envs
        stepped = np.ones(n, dtype=bool) if stepped is None else stepped
        next_ok = np.isfinite(next_flat).all(axis=1)
        action_ok = np.isfinite(action).all(axis=1)
        reward_ok = np.isfinite(raw_reward)
        scorable = stepped & self._obs_ok & next_ok & reward_ok & action_ok

        skipped = np.full(n, None, dtype=object)
        if not scorable.all():
            # Lowest priority first, so that the single-env wrapper's first reason wins.
            for failed, reason in (
                (~action_ok, SKIP_ACTION),
                (~reward_ok, SKIP_REWARD),
                (~next_ok, SKIP_OBS_AFTER),
                (~self._obs_ok, SKIP_OBS_BEFORE),
                (~stepped, SKIP_AUTORESET),
            ):
                skipped[failed] = reason

        alpha = self.trainer.alpha  # the weight of this step's bonus (updates may move it)
        bonus_on = self.trainer.bonus_on  # none before the first update, by default
        fast = self.trainer.fast
        stale = np.flatnonzero(scorable & ~self._z_ok)
        encoder_input = next_flat if next_ok.all() else np.where(next_ok[:, None], next_flat, 0.0)
        if stale.size:
            encoder_input = np.concatenate((self._flat_obs[stale], encoder_input))
        latents = fast.encode_batch(encoder_input)
        self._z[stale] = latents[: stale.size]
        next_z = latents[stale.size :]

        log_q = np.full(n, np.nan)
        bonus = np.zeros(n)
        updated = False
        rows = np.flatnonzero(scorable)
        if rows.size:
            log_q[rows] = fast.log_prob_batch(
                self._z[rows], action[rows], next_z[rows], self._prev_action[rows]
            )
            finite = np.isfinite(log_q)
            if not finite[rows].all():
                bad = rows[~finite[rows]]
                log_q[bad], skipped[bad], scorable[bad] = np.nan, SKIP_LOG_Q, False
                rows = np.flatnonzero(scorable)
            if bonus_on:
                bonus[rows] = alpha * log_q[rows]
            row_action, row_prev = action[rows], self._prev_action[rows]
            if not self.frozen and rows.size:
                updated = self.trainer.add_batch(
                    self._flat_obs[rows], row_action, next_flat[rows], row_prev
                )
        bits = -log_q / LOG_2

        self._flat_obs[stepped] = next_flat[stepped]
        self._obs_ok[stepped] = next_ok[stepped]
        self._z[stepped] = next_z[stepped]
        self._z_ok[stepped] = next_ok[stepped]
        if updated:
            self._z_ok[:] = False  # weights changed: re-encode with them next step
        self._prev_action[stepped] = np.where(action_ok[stepped, None], action[stepped], 0.0)
        self._raw_return[stepped] += raw_reward[stepped]
        self._shaped_return[stepped] += raw_reward[stepped] + bonus[stepped]
        self._bits_sum[scorable] += bits[scorable]
        self._scored += scorable
        self._length += stepped
        return BatchScores(log_q, bonus, bits, skipped, alpha, bonus_on)

    def episode_stats(self) -> dict[str, np.ndarray]:
        """Each row's current episode: raw and shaped return, mean bits per step, length."""
        return {
            "raw_return": self._raw_return.copy(),
            "shaped_return": self._shaped_return.copy(),
            "bits_per_step": self._bits_sum / np.maximum(self._scored, 1),
            "length": self._length.copy(),
        }

    def relabel_bonus(self, *args: Any, **kwargs: Any) -> np.ndarray:
        """:func:`terl_wrappers.relabel.relabel_bonus` with this model, spaces and alpha."""
        return relabel_bonus(
            self.trainer.model,
            self.flatten,
            self.normalize,
            self.trainer.bonus_weight,
            *args,
            **kwargs,
        )


def _autoreset_mode(env: VectorEnv[Any, Any, Any]) -> AutoresetMode:
    mode = env.metadata.get("autoreset_mode")
    if mode is None:
        gym.logger.warn(
            f"{env} has no `autoreset_mode` in its metadata; TrajectoryEntropyVectorWrapper "
            "assumes AutoresetMode.NEXT_STEP (Gymnasium's default)."
        )
        return AutoresetMode.NEXT_STEP
    return mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)


class SharedModelControls:
    """What the vector wrappers of one shared model have in common: alpha, freezing, relabeling
    and the model file. Needs ``self.trainer`` (the shared trainer) and ``self._core`` (its
    :class:`BatchedTrajectoryEntropy`)."""

    trainer: OnlineEntropyTrainer
    _core: BatchedTrajectoryEntropy

    @property
    def alpha(self) -> float:
        """Weight of the bonus; may be changed between steps (under ``target_bits`` it moves
        by itself after every model update)."""
        return self.trainer.alpha

    @alpha.setter
    def alpha(self, value: float) -> None:
        self.trainer.alpha = value

    @property
    def target_bits(self) -> float | None:
        """The bits per step alpha holds by dual ascent, or ``None`` for a fixed alpha."""
        return self.trainer.target_bits

    @property
    def model(self) -> TrajectoryEntropyModel:
        """The shared encoder and action predictor."""
        return self.trainer.model

    @property
    def frozen(self) -> bool:
        """Whether the model is frozen (no storing, no training)."""
        return self._core.frozen

    def freeze(self) -> None:
        """Stop storing transitions and training; rewards become deterministic."""
        self._core.frozen = True

    def unfreeze(self) -> None:
        """Resume storing transitions and training."""
        self._core.frozen = False

    def relabel_bonus(
        self,
        obs: Any,
        action: Any,
        next_obs: Any,
        prev_action: Any,
        *,
        episode_start: Any = None,
        normalized_actions: bool = False,
    ) -> np.ndarray:
        """The bonus ``alpha * log q`` of stored transitions with the current shared model.

        See :meth:`terl_wrappers.TrajectoryEntropyWrapper.relabel_bonus`; ``obs`` and
        ``next_obs`` are batched like this vector env's observations.
        """
        return self._core.relabel_bonus(
            obs,
            action,
            next_obs,
            prev_action,
            episode_start=episode_start,
            normalized_actions=normalized_actions,
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the shared model and its optimizer to ``path`` atomically (no replay).

        The file is the single-env wrapper's format: a ``TrajectoryEntropyWrapper`` on the same
        spaces and model settings loads it.
        """
        return self.trainer.save(path)

    def load(self, path: str | os.PathLike[str]) -> None:
        """Load a model file written by this wrapper or by ``TrajectoryEntropyWrapper.save``.

        The weights, the optimizers' moments, the update count and a learned alpha come from the
        file; the learning rates (``learning_rate``, ``alpha_lr``) stay this wrapper's config's.

        Raises:
            FileNotFoundError: If ``path`` does not exist.
            ValueError: If the file is no such checkpoint or was made for other spaces.
        """
        self.trainer.load(path)
        self._core.invalidate_latents()


class TrajectoryEntropyVectorWrapper(
    SharedModelControls, VectorWrapper, gym.utils.RecordConstructorArgs
):
    """TERL's bonus for every sub-environment of a vector env, from one shared model.

    One encoder and one action predictor serve all sub-environments: each vector step runs one
    batched encoder pass and one predictor pass over the sub-environments (NumPy, on the CPU),
    and the pooled transitions train the model. Per sub-environment everything is as in
    :class:`~terl_wrappers.TrajectoryEntropyWrapper`: the reward is
    ``r + alpha * log q(a_t | z_t, z_{t+1}, a_{t-1})``, the previous action is zero at an
    episode's first step, no transition crosses an episode boundary, non-finite steps are
    skipped.

    Every Gymnasium 1.x autoreset mode (``env.metadata["autoreset_mode"]``) is handled:

    - ``NEXT_STEP`` (the default): the step after an episode's end resets that sub-environment
      and ignores its action; that step is neither scored nor trained on (its ``terl_skipped``
      says so, its reward is the inner env's 0.0).
    - ``SAME_STEP``: the observation returned for a finished sub-environment is already the
      reset one; the last transition is scored with ``info["final_obs"]``.
    - ``DISABLED``: reset finished sub-environments with ``reset(options={"reset_mask": m})``;
      stepping one before that raises :class:`gymnasium.error.ResetNeeded`.

    ``info`` holds, batched with Gymnasium's ``_key`` masks, ``terl_raw_reward``,
    ``terl_log_q``, ``terl_bonus``, ``terl_bits``, ``terl_alpha`` (float64 arrays),
    ``terl_bonus_on`` (bool array: ``False`` before the shared model's first update, when no
    bonus is paid, unless ``bonus_before_first_update``) and ``terl_skipped`` (object array of
    ``None`` or a reason); when sub-environments finish, ``info["terl_episode"]`` has arrays
    ``raw_return``, ``shaped_return``, ``bits_per_step``, ``length``, valid where
    ``info["_terl_episode"]`` (:func:`terl_wrappers.episodes.finished_episodes` reads them).

    Training: ``learning_starts``, ``batch_size`` and ``buffer_size`` count pooled transitions;
    ``train_every`` counts *vector* steps. With the default 8 the shared model gets as many
    updates per vector step as each of ``num_envs`` single-env wrappers gets per own step (each
    batch drawn from ``num_envs`` times the data) at ``1 / num_envs`` of their compute. For the
    single-env wrapper's updates per transition, use ``train_every=1`` and
    ``gradient_steps=8 // num_envs`` or more.

    Args:
        env: The vector environment; its single action space must be a Box.
        config: The settings (default: :class:`~terl_wrappers.online_trainer.TerlConfig`'s).
        **settings: Fields of :class:`~terl_wrappers.online_trainer.TerlConfig` by name
            (``alpha``, ``target_bits``, ``learning_starts``, ``train_every``, ``batch_size``,
            ``hidden_dim``, ``observation_keys``, ``seed``, ...), replacing ``config``'s.

    Raises:
        TypeError: If the action space is not a Box, the observations cannot be flattened, or a
            setting's name is unknown.
        ValueError: If alpha or another setting is out of range.

    Attributes:
        config: The settings it was built with (its ``alpha`` is the starting value, its
            ``train_every`` counts vector steps).
        trainer: The :class:`~terl_wrappers.OnlineEntropyTrainer` shared by all sub-envs: the
            model, its optimizer and the replay.
        autoreset_mode: The inner vector env's autoreset mode, read from its metadata.

    Example:
        >>> import gymnasium as gym
        >>> from terl_wrappers import TrajectoryEntropyVectorWrapper
        >>> envs = TrajectoryEntropyVectorWrapper(
        ...     gym.make_vec("Pendulum-v1", num_envs=4, vectorization_mode="sync"), alpha=0.01
        ... )
        >>> obs, info = envs.reset(seed=0)
        >>> obs, rewards, terminations, truncations, info = envs.step(envs.action_space.sample())
        >>> bool((rewards == info["terl_raw_reward"]).all())  # no bonus before the first update
        True
        >>> bool(info["terl_bonus_on"].any()), info["terl_log_q"].shape  # log q is measured
        (False, (4,))
    """

    def __init__(
        self, env: VectorEnv[Any, Any, Any], config: TerlConfig | None = None, **settings: Any
    ) -> None:
        config = TerlConfig.with_settings(config, **settings)
        # Every setting by name, so that ``TrajectoryEntropyVectorWrapper(env, **kwargs)``
        # rebuilds it.
        gym.utils.RecordConstructorArgs.__init__(self, **asdict(config))
        VectorWrapper.__init__(self, env)
        self.config = config
        self.autoreset_mode = _autoreset_mode(env)
        self.trainer, flattener, normalizer = make_trainer(
            env.single_observation_space, env.single_action_space, config, env.num_envs
        )
        self._core = BatchedTrajectoryEntropy(self.trainer, flattener, normalizer, env.num_envs)
        warn_if_normalized(env)
        # NEXT_STEP: rows whose next step is a reset step; DISABLED: rows awaiting reset().
        self._pending_reset = np.zeros(env.num_envs, dtype=bool)
        self._all_rows = np.ones(env.num_envs, dtype=bool)

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Any, dict[str, Any]]:
        """Reset all sub-environments, or those in ``options["reset_mask"]``."""
        mask = None
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
        obs, info = self.env.reset(seed=seed, options=options)
        self._core.begin(self._core.flatten.batch(obs, self.num_envs), mask)
        self._pending_reset[self._all_rows if mask is None else mask] = False
        return obs, info

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step all sub-environments; rewards are ``r + alpha * log q`` (float64 array)."""
        core = self._core
        if not core.started:
            raise gym.error.ResetNeeded("call reset() before step()")
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and self._pending_reset.any():
            raise gym.error.ResetNeeded(
                f"sub-environments {np.flatnonzero(self._pending_reset).tolist()} ended and "
                "autoreset is disabled: reset them with "
                "reset(options={'reset_mask': mask}) before stepping"
            )
        check_action_shape(actions, self.action_space)
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        raw = np.asarray(rewards, dtype=np.float64)
        done = np.logical_or(terminations, truncations)
        next_flat = core.flatten.batch(obs, self.num_envs)
        continue_flat = next_flat
        stepped = None
        if mode == AutoresetMode.NEXT_STEP:
            stepped = ~self._pending_reset
        elif mode == AutoresetMode.SAME_STEP and done.any():
            next_flat = self._with_final_observations(next_flat, done, infos)

        scores = core.step(core.normalize.batch(actions), next_flat, raw, stepped)

        infos = dict(infos)
        for key, value in (
            (INFO_RAW_REWARD, raw),
            (INFO_LOG_Q, scores.log_q),
            (INFO_BONUS, scores.bonus),
            (INFO_BITS, scores.bits),
            (INFO_ALPHA, np.full(self.num_envs, scores.alpha)),
            (INFO_BONUS_ON, np.full(self.num_envs, scores.bonus_on)),
            (INFO_SKIPPED, scores.skipped),
        ):
            infos[key] = value
            infos[f"_{key}"] = self._all_rows
        if done.any():
            infos[INFO_EPISODE] = core.episode_stats()
            infos[f"_{INFO_EPISODE}"] = done

        if mode == AutoresetMode.NEXT_STEP:
            core.begin(continue_flat, self._pending_reset)
            self._pending_reset = done
        elif mode == AutoresetMode.SAME_STEP:
            if done.any():
                core.begin(continue_flat, done)
        else:
            self._pending_reset = done
        return obs, raw + scores.bonus, terminations, truncations, infos

    def _with_final_observations(
        self, next_flat: np.ndarray, done: np.ndarray, infos: dict[str, Any]
    ) -> np.ndarray:
        if "final_obs" not in infos:
            raise KeyError(
                "autoreset mode SAME_STEP but the vector env's info has no 'final_obs' for the "
                f"finished sub-environments {np.flatnonzero(done).tolist()}"
            )
        scored = next_flat.copy()
        for i in np.flatnonzero(done):
            scored[i] = self._core.flatten(infos["final_obs"][i])
        return scored
