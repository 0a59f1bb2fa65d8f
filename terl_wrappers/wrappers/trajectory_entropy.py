"""The algorithm-agnostic TERL reward wrapper."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch

from terl_wrappers.entropy_model import LOG_2, EntropyModelConfig, TrajectoryEntropyModel
from terl_wrappers.online_trainer import OnlineEntropyTrainer, TrainingConfig
from terl_wrappers.relabel import relabel_bonus
from terl_wrappers.spaces import ActionNormalizer, ObservationFlattener

#: ``info`` key: the inner environment's reward ``r_t``.
INFO_RAW_REWARD = "terl_raw_reward"
#: ``info`` key: ``log q(a_t | z_t, z_{t+1}, a_{t-1})`` in nats (NaN on a skipped step).
INFO_LOG_Q = "terl_log_q"
#: ``info`` key: the bonus ``alpha * log q`` added to the reward (0.0 on a skipped step).
INFO_BONUS = "terl_bonus"
#: ``info`` key: ``-log2 q``, the step's bits (NaN on a skipped step).
INFO_BITS = "terl_bits"
#: ``info`` key: why the step was neither scored nor trained on, or ``None``.
INFO_SKIPPED = "terl_skipped"
#: ``info`` key: the weight alpha the step's bonus used (it moves under ``target_bits``).
INFO_ALPHA = "terl_alpha"
#: ``info`` key, set when an episode ends: raw and shaped return, mean bits per step, length.
INFO_EPISODE = "terl_episode"

#: :data:`INFO_SKIPPED` reasons, shared with the vector wrappers.
SKIP_OBS_BEFORE = "non-finite observation before the step"
SKIP_OBS_AFTER = "non-finite observation after the step"
SKIP_REWARD = "non-finite reward"
SKIP_ACTION = "non-finite action"
SKIP_LOG_Q = "non-finite log q (an observation or action far outside what the model has seen)"


def check_action_shape(action: Any, space: gym.spaces.Box) -> None:
    """Raise ValueError unless ``action`` has the shape of ``space`` (before the env steps).

    NumPy would broadcast a ``(1,)`` action onto a 2-dimensional Box without a word.
    """
    shape = np.shape(action)
    if shape != space.shape:
        raise ValueError(f"action of shape {shape} for an action space of shape {space.shape}")


class TrajectoryEntropyWrapper(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Adds TERL's information bonus ``alpha * log q(a_t | z_t, z_{t+1}, a_{t-1})`` to the reward.

    The wrapper owns an encoder ``z = e(s)`` and an action predictor ``q`` (see
    :class:`~terl_wrappers.TrajectoryEntropyModel`) and trains them online, on its own replay of
    the transitions it sees, to maximize ``log q``. Any agent that maximizes the shaped reward then
    also lowers the entropy of its action trajectories given its state trajectories: its actions
    become predictable. The agent needs no change.

    Observations (Box, or Dict of Box as DMC returns them, or anything Gymnasium can flatten) are
    flattened to float32 for the encoder; actions are normalized onto ``[-1, 1]`` from the action
    space's bounds. At the first step of an episode the previous action is zero. Transitions never
    cross an episode boundary. What the agent receives (observations, actions) is unchanged.

    ``info`` of every step holds :data:`INFO_RAW_REWARD` (``"terl_raw_reward"``),
    :data:`INFO_LOG_Q` (``"terl_log_q"``, nats), :data:`INFO_BONUS` (``"terl_bonus"``),
    :data:`INFO_BITS` (``"terl_bits"``), :data:`INFO_ALPHA` (``"terl_alpha"``) and
    :data:`INFO_SKIPPED` (``"terl_skipped"``: ``None``, or why a step was neither scored nor
    trained on, e.g. a non-finite observation from the inner env). At the end of an episode
    :data:`INFO_EPISODE` (``"terl_episode"``) holds ``raw_return``, ``shaped_return``,
    ``bits_per_step`` and ``length``; the next step needs a ``reset()``.

    Alpha: the paper grid-searched it per task (1e-4 on walker-walk, 1e-5 elsewhere). With
    ``target_bits`` the wrapper sets it itself: alpha becomes a dual variable that holds the
    predictor's bits per step at the target (grows while the agent's actions cost more bits,
    shrinks while they cost fewer), and ``alpha`` is its starting value.

    Determinism: while training, the weights change between steps, so replaying the same actions
    gives other rewards and ``check_env``'s step-determinism test cannot hold. Call
    :meth:`freeze` (and seed the wrapper) to make rewards a fixed function of the transition;
    frozen, the wrapper passes :func:`gymnasium.utils.env_checker.check_env`.

    Args:
        env: The environment to wrap; its action space must be a Box.
        alpha: Weight of the bonus; the paper uses 1e-4 on walker-walk and 1e-5 elsewhere.
            ``0.0`` returns the raw reward (the model still trains, for diagnostics). With
            ``target_bits``, the starting value.
        target_bits: Bits per step (``-log2 q``) for alpha to hold by dual ascent, or ``None``
            for a fixed alpha. Bits of continuous actions are differential: a sharp predictor
            gives negative values (e.g. -5 on a 6-dimensional action).
        alpha_lr: Adam learning rate of ``log alpha`` under ``target_bits``.
        learning_starts: Transitions collected before the first update.
        train_every: One round of updates every this many transitions. Each update costs a few
            milliseconds on a CPU, so the default amortizes it to well under a millisecond a step.
        gradient_steps: Updates per round.
        batch_size: Transitions per update.
        learning_rate: Adam learning rate of encoder and predictor.
        buffer_size: Transitions kept for training.
        latent_dim: Size of ``z``.
        hidden_dim: Width of the hidden layers of both networks.
        log_std_bounds: Bounds of the predictor's log standard deviation; the upper bound on
            ``log q`` per action dimension is ``-log_std_bounds[0] - 0.92``.
        observation_keys: For Dict observations, the keys the encoder reads (default: all).
        device: Torch device of the model's updates. Per-step scoring always runs on the CPU.
        seed: Seeds the model's initialization and its replay sampling.

    Raises:
        TypeError: If the action space is not a Box, the observation space cannot be flattened
            into a vector, or alpha is not a number.
        ValueError: If alpha is negative or not finite, or a training setting is out of range;
            from :meth:`step`, if the action's shape is not the action space's.
        gymnasium.error.ResetNeeded: From :meth:`step`, before the first ``reset()`` or after
            an episode ended.

    Attributes:
        trainer: The :class:`~terl_wrappers.OnlineEntropyTrainer` that holds the model, its
            optimizer and the replay (``trainer.num_updates``, ``trainer.last_loss``).

    Example:
        >>> import gymnasium as gym
        >>> from terl_wrappers import TrajectoryEntropyWrapper
        >>> env = TrajectoryEntropyWrapper(gym.make("Pendulum-v1"), alpha=0.01, seed=0)
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> reward == info["terl_raw_reward"] + 0.01 * info["terl_log_q"]
        True
        >>> round(info["terl_bits"] * -0.6931471805599453, 6) == round(info["terl_log_q"], 6)
        True
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        alpha: float = 1e-5,
        *,
        target_bits: float | None = None,
        alpha_lr: float = 3e-4,
        learning_starts: int = 1_000,
        train_every: int = 8,
        gradient_steps: int = 1,
        batch_size: int = 256,
        learning_rate: float = 1e-4,
        buffer_size: int = 100_000,
        latent_dim: int = 30,
        hidden_dim: int = 256,
        log_std_bounds: tuple[float, float] = (-5.0, 2.0),
        observation_keys: tuple[str, ...] | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            alpha=alpha,
            target_bits=target_bits,
            alpha_lr=alpha_lr,
            learning_starts=learning_starts,
            train_every=train_every,
            gradient_steps=gradient_steps,
            batch_size=batch_size,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            latent_dim=latent_dim,
            hidden_dim=hidden_dim,
            log_std_bounds=log_std_bounds,
            observation_keys=observation_keys,
            device=str(device),
            seed=seed,
        )
        gym.Wrapper.__init__(self, env)
        self._normalize_action = ActionNormalizer(env.action_space)
        self._flatten = ObservationFlattener(env.observation_space, observation_keys)
        self.trainer = OnlineEntropyTrainer(
            EntropyModelConfig(
                obs_dim=self._flatten.dim,
                action_dim=self._normalize_action.dim,
                latent_dim=latent_dim,
                hidden_dim=hidden_dim,
                log_std_min=float(log_std_bounds[0]),
                log_std_max=float(log_std_bounds[1]),
            ),
            TrainingConfig(
                learning_rate=learning_rate,
                batch_size=batch_size,
                buffer_size=buffer_size,
                learning_starts=learning_starts,
                train_every=train_every,
                gradient_steps=gradient_steps,
                target_bits=target_bits,
                alpha_lr=alpha_lr,
            ),
            device=device,
            seed=seed,
            alpha=alpha,
        )
        self._frozen = False
        self._zero_action = np.zeros(self._normalize_action.dim, dtype=np.float32)
        self._begin_episode(None)

    # ----------------------------------------------------------------------------- properties
    @property
    def alpha(self) -> float:
        """Weight of the bonus; may be changed between steps (e.g. by an alpha schedule).

        Under ``target_bits`` it moves by itself after every model update.
        """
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
        """The encoder and action predictor being trained."""
        return self.trainer.model

    @property
    def frozen(self) -> bool:
        """Whether the model is frozen (no storing, no training)."""
        return self._frozen

    def freeze(self) -> None:
        """Stop storing transitions and training; rewards become deterministic."""
        self._frozen = True

    def unfreeze(self) -> None:
        """Resume storing transitions and training."""
        self._frozen = False

    # ---------------------------------------------------------------------------- gym methods
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the inner env and start a new action history (previous action = zeros)."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._begin_episode(obs)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the inner env and return ``r + alpha * log q`` as a Python float."""
        if self._flat_obs is None:
            raise gym.error.ResetNeeded(
                "call reset() before step()"
                if self._episode_length == 0
                else "the episode ended (terminated or truncated): call reset() before step()"
            )
        check_action_shape(action, self.action_space)
        normalized = self._normalize_action(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        raw_reward = float(reward)
        next_flat = self._flatten(obs)
        next_ok = bool(np.isfinite(next_flat).all())
        alpha = self.trainer.alpha

        skipped = self._skip_reason(next_ok, raw_reward, normalized)
        log_q = bits = math.nan
        bonus = 0.0
        if skipped is None:
            fast = self.trainer.fast
            if self._z is None:
                self._z = fast.encode(self._flat_obs)
            next_z = fast.encode(next_flat)
            log_q = fast.log_prob(self._z, normalized, next_z, self._prev_action)
            if not math.isfinite(log_q):
                skipped, log_q = SKIP_LOG_Q, math.nan
        if skipped is None:
            bonus = alpha * log_q
            bits = -log_q / LOG_2
            if not self._frozen and self.trainer.add(
                self._flat_obs, normalized, next_flat, self._prev_action
            ):
                next_z = None  # weights changed: re-encode s_{t+1} with them next step
            self._z = next_z
            self._episode_bits += bits
            self._episode_scored += 1
        else:
            self._z = None

        shaped = raw_reward + bonus
        self._flat_obs, self._obs_ok = next_flat, next_ok
        self._prev_action = normalized if np.isfinite(normalized).all() else self._zero_action
        self._episode_raw += raw_reward
        self._episode_shaped += shaped
        self._episode_length += 1

        info = dict(info)
        info[INFO_RAW_REWARD] = raw_reward
        info[INFO_LOG_Q] = log_q
        info[INFO_BONUS] = bonus
        info[INFO_BITS] = bits
        info[INFO_ALPHA] = alpha
        info[INFO_SKIPPED] = skipped
        terminated, truncated = bool(terminated), bool(truncated)
        if terminated or truncated:
            info[INFO_EPISODE] = {
                "raw_return": self._episode_raw,
                "shaped_return": self._episode_shaped,
                "bits_per_step": self._episode_bits / max(self._episode_scored, 1),
                "length": self._episode_length,
            }
            # No transition may cross the episode's end: the next step needs a reset().
            self._flat_obs = None
        return obs, shaped, terminated, truncated, info

    # ------------------------------------------------------------------------------ relabel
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
        """The bonus ``alpha * log q`` of a batch of stored transitions, with the current model.

        For off-policy agents that keep their own replay: the paper recomputes
        ``r* = r + alpha * log q`` at update time; add this to the stored raw rewards
        (``info["terl_raw_reward"]``). Arguments as :func:`terl_wrappers.relabel.relabel_bonus`
        describes: batched observations as the env returns them, actions in the action space's
        units (or on ``[-1, 1]`` with ``normalized_actions=True``), and an optional
        ``episode_start`` mask for rows whose previous action is the zero start action.

        Example:
            >>> import gymnasium as gym, numpy as np
            >>> from terl_wrappers import TrajectoryEntropyWrapper
            >>> env = TrajectoryEntropyWrapper(gym.make("Pendulum-v1"), alpha=0.1, seed=0)
            >>> obs, _ = env.reset(seed=0)
            >>> action = np.array([0.5], np.float32)
            >>> next_obs, reward, *_, info = env.step(action)
            >>> bonus = env.relabel_bonus(obs[None], action[None], next_obs[None],
            ...                           np.zeros((1, 1)), episode_start=[True])
            >>> bool(np.isclose(bonus[0], info["terl_bonus"], atol=1e-5))
            True
        """
        return relabel_bonus(
            self.trainer.model,
            self._flatten,
            self._normalize_action,
            self.trainer.alpha,
            obs,
            action,
            next_obs,
            prev_action,
            episode_start=episode_start,
            normalized_actions=normalized_actions,
        )

    # ----------------------------------------------------------------------------- save/load
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the model and its optimizer to ``path`` atomically (the replay is not saved)."""
        return self.trainer.save(path)

    def load(self, path: str | os.PathLike[str]) -> None:
        """Load a file written by :meth:`save` for the same spaces and model settings.

        Raises:
            FileNotFoundError: If ``path`` does not exist.
            ValueError: If the file is no such checkpoint or was made for other spaces.
        """
        self.trainer.load(path)
        self._z = None

    # ------------------------------------------------------------------------------- helpers
    def _begin_episode(self, obs: Any) -> None:
        self._flat_obs = None if obs is None else self._flatten(obs)
        self._obs_ok = self._flat_obs is not None and bool(np.isfinite(self._flat_obs).all())
        self._z = None
        self._prev_action = self._zero_action
        self._episode_raw = 0.0
        self._episode_shaped = 0.0
        self._episode_bits = 0.0
        self._episode_scored = 0
        self._episode_length = 0

    def _skip_reason(self, next_ok: bool, raw_reward: float, action: np.ndarray) -> str | None:
        if not self._obs_ok:
            return SKIP_OBS_BEFORE
        if not next_ok:
            return SKIP_OBS_AFTER
        if not math.isfinite(raw_reward):
            return SKIP_REWARD
        if not np.isfinite(action).all():
            return SKIP_ACTION
        return None
