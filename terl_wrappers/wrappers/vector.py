"""TERL for Gymnasium vector environments: one shared model, batched scoring, pooled training.

Per sub-environment the semantics are the single-env wrapper's
(:class:`~terl_wrappers.TrajectoryEntropyWrapper`): zero previous action at the start of an
episode, no transition across an episode boundary, non-finite steps skipped with the same
reasons. The scoring is :class:`terl_wrappers.scoring.BatchScorer`'s; this module maps
Gymnasium's autoreset modes onto it.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper

from terl_wrappers.online_trainer import TerlConfig
from terl_wrappers.scoring import (
    BatchScorer,
    InfoKey,
    ScorerControls,
    check_action_shape,
    warn_if_normalized,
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


class TrajectoryEntropyVectorWrapper(
    ScorerControls, VectorWrapper, gym.utils.RecordConstructorArgs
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

    ``info`` holds the single-env wrapper's entries (:class:`~terl_wrappers.scoring.InfoKey`)
    as arrays, each with Gymnasium's ``_key`` mask: ``terl_raw_reward``, ``terl_log_q``,
    ``terl_bonus``, ``terl_bits`` and ``terl_alpha`` (the weight of the step's bonus; it moves
    under ``target_bits``) as float64 arrays, ``terl_bonus_on`` (bool array: ``False`` before the
    shared model's first update, when no bonus is paid, unless ``bonus_before_first_update``) and
    ``terl_skipped`` (object array of ``None`` or a :class:`~terl_wrappers.scoring.SkipReason`).
    When sub-environments finish, ``info["terl_episode"]`` has arrays ``raw_return``,
    ``shaped_return``, ``bits_per_step``, ``length``, valid where ``info["_terl_episode"]``
    (:func:`terl_wrappers.episodes.finished_episodes` reads them).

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
        self._scorer = BatchScorer(
            env.single_observation_space, env.single_action_space, config, env.num_envs
        )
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
        self._scorer.begin(self._scorer.flatten.batch(obs, self.num_envs), mask)
        self._pending_reset[self._all_rows if mask is None else mask] = False
        return obs, info

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step all sub-environments; rewards are ``r + alpha * log q`` (float64 array)."""
        scorer = self._scorer
        if not scorer.started:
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
        next_flat = scorer.flatten.batch(obs, self.num_envs)
        continue_flat = next_flat
        stepped = None
        if mode == AutoresetMode.NEXT_STEP:
            stepped = ~self._pending_reset
        elif mode == AutoresetMode.SAME_STEP and done.any():
            next_flat = self._with_final_observations(next_flat, done, infos)

        shaped, entries = scorer.step(scorer.normalize.batch(actions), next_flat, raw, stepped)

        infos = dict(infos)
        for key, value in entries.items():
            infos[key] = value
            infos[f"_{key}"] = self._all_rows
        if done.any():
            infos[InfoKey.EPISODE] = scorer.episode_entries()
            infos[f"_{InfoKey.EPISODE}"] = done

        if mode == AutoresetMode.NEXT_STEP:
            scorer.begin(continue_flat, self._pending_reset)
            self._pending_reset = done
        elif mode == AutoresetMode.SAME_STEP:
            if done.any():
                scorer.begin(continue_flat, done)
        else:
            self._pending_reset = done
        return obs, shaped, terminations, truncations, infos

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
            scored[i] = self._scorer.flatten(infos["final_obs"][i])
        return scored
