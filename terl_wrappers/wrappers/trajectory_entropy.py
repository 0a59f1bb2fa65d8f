"""The algorithm-agnostic TERL reward wrapper."""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from terl_wrappers.entropy_model import LOG_2, TrajectoryEntropyModel
from terl_wrappers.online_trainer import OnlineEntropyTrainer, TerlConfig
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
#: ``info`` key: whether the bonus was paid (``False`` before the model's first update, unless
#: ``bonus_before_first_update``).
INFO_BONUS_ON = "terl_bonus_on"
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


def all_finite(x: np.ndarray) -> bool:
    """``bool(np.isfinite(x).all())`` for a float array; for a small one at a third of its cost.

    A finite sum of the entries as Python floats proves every entry finite (a NaN or an infinity
    makes the sum NaN or infinite). Float32 entries cannot overflow that sum; where it is not
    finite for another reason (float64 entries near their range) the entries are tested one by one.
    """
    if x.ndim == 1 and x.size <= 256:  # beyond a few hundred, tolist costs more than the ufuncs
        return math.isfinite(sum(x.tolist())) or bool(np.isfinite(x).all())
    return bool(np.isfinite(x).all())


def scored_action_space(action_space: gym.Space[Any], config: TerlConfig) -> gym.spaces.Box:
    """The Box whose bounds the wrapper normalizes actions by: the env's, or ``action_bounds``.

    Raises:
        TypeError: If the action space is not a Box.
        ValueError: If it has an infinite bound and ``action_bounds`` is not given, or
            ``action_bounds`` does not fit its shape.
    """
    if not isinstance(action_space, gym.spaces.Box):
        raise TypeError(
            f"TERL scores continuous actions: it needs a Box action space, got {action_space}"
        )
    if config.action_bounds is None:
        if not (np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()):
            raise ValueError(
                f"the action space {action_space} has infinite bounds, so TERL cannot normalize "
                "the actions it scores. Put TERL inside the wrapper that widens the bounds (e.g. "
                "ClipAction(TrajectoryEntropyWrapper(env)), as PPO's recipes do), or give the "
                "bounds the env really acts within: action_bounds=(low, high)"
            )
        return action_space
    low, high = (np.asarray(b, dtype=np.float64) for b in config.action_bounds)
    try:
        low, high = (np.broadcast_to(b, action_space.shape) for b in (low, high))
    except ValueError:
        raise ValueError(
            f"action_bounds {config.action_bounds} do not fit the action shape "
            f"{action_space.shape}: give scalars or one value per action entry"
        ) from None
    dtype = action_space.dtype
    return gym.spaces.Box(low.astype(dtype), high.astype(dtype), dtype=dtype)


#: Wrappers inside which TERL's "raw" reward or its observations would be normalized ones.
_NORMALIZERS: tuple[type, ...] = (
    gym.wrappers.NormalizeReward,
    gym.wrappers.NormalizeObservation,
    gym.wrappers.vector.NormalizeReward,
    gym.wrappers.vector.NormalizeObservation,
)


def warn_if_normalized(env: Any, extra: tuple[type, ...] = ()) -> None:
    """Warn once if a reward or observation normalizer is inside TERL (``env`` or below it).

    TERL's ``terl_raw_reward`` and ``raw_return`` are then normalized rewards, and its model
    learns on normalized observations whose scale drifts; normalizers belong outside TERL.
    """
    kinds = _NORMALIZERS + extra
    layer, seen = env, 0
    while layer is not None and seen < 100:
        if isinstance(layer, kinds):
            warnings.warn(
                f"TERL wraps {type(layer).__name__}: its terl_raw_reward and raw_return will be "
                "normalized rewards, and its model learns on normalized observations. Put the "
                "normalizer outside TERL (e.g. NormalizeReward(TrajectoryEntropyWrapper(env)), "
                "VecNormalize(TerlVecEnvWrapper(venv))); docs/tutorials/ppo.md has the order",
                UserWarning,
                stacklevel=3,
            )
            return
        layer = getattr(layer, "env", None) or getattr(layer, "venv", None)
        seen += 1


def make_trainer(
    observation_space: gym.Space[Any],
    action_space: gym.Space[Any],
    config: TerlConfig,
    num_envs: int = 1,
) -> tuple[OnlineEntropyTrainer, ObservationFlattener, ActionNormalizer]:
    """The trainer, observation flattener and action normalizer of a TERL wrapper.

    ``config.train_every`` counts steps of the (vector) env: the trainer gets
    ``train_every * num_envs`` pooled transitions.

    Raises:
        TypeError: If the action space is not a Box or the observations cannot be flattened.
        ValueError: If the action space has an infinite bound and ``config.action_bounds`` is
            not given (:func:`scored_action_space`).
    """
    normalizer = ActionNormalizer(scored_action_space(action_space, config))
    flattener = ObservationFlattener(observation_space, config.observation_keys)
    trainer = OnlineEntropyTrainer(
        config.model_config(obs_dim=flattener.dim, action_dim=normalizer.dim),
        replace(config, train_every=config.train_every * num_envs),
    )
    return trainer, flattener, normalizer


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
    :data:`INFO_BITS` (``"terl_bits"``), :data:`INFO_ALPHA` (``"terl_alpha"``),
    :data:`INFO_BONUS_ON` (``"terl_bonus_on"``) and
    :data:`INFO_SKIPPED` (``"terl_skipped"``: ``None``, or why a step was neither scored nor
    trained on, e.g. a non-finite observation from the inner env). At the end of an episode
    :data:`INFO_EPISODE` (``"terl_episode"``) holds ``raw_return``, ``shaped_return``,
    ``bits_per_step`` and ``length``; the next step needs a ``reset()``.

    Warm-up: no bonus is paid until the model's first update (``learning_starts``
    transitions): an untrained predictor scores any action at 50-90 bits per step, and its
    ``log q`` would only add noise to the agent's first rewards. ``log q`` and the bits are
    measured from the first step, and :data:`INFO_BONUS_ON` says whether the bonus was paid;
    ``bonus_before_first_update=True`` pays it from the first step.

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
        config: The settings (default: :class:`~terl_wrappers.online_trainer.TerlConfig`'s).
        **settings: Fields of :class:`~terl_wrappers.online_trainer.TerlConfig` by name
            (``alpha``, ``target_bits``, ``learning_starts``, ``train_every``, ``batch_size``,
            ``hidden_dim``, ``observation_keys``, ``seed``, ...), replacing ``config``'s.

    Raises:
        TypeError: If the action space is not a Box, the observation space cannot be flattened
            into a vector, a setting's name is unknown, or alpha is not a number.
        ValueError: If alpha is negative or not finite, or another setting is out of range;
            from :meth:`step`, if the action's shape is not the action space's.
        gymnasium.error.ResetNeeded: From :meth:`step`, before the first ``reset()`` or after
            an episode ended.

    Attributes:
        config: The settings it was built with (its ``alpha`` is the starting value).
        trainer: The :class:`~terl_wrappers.OnlineEntropyTrainer` that holds the model, its
            optimizer and the replay (``trainer.num_updates``, ``trainer.last_loss``).

    Example:
        >>> import gymnasium as gym
        >>> from terl_wrappers import TrajectoryEntropyWrapper
        >>> env = TrajectoryEntropyWrapper(gym.make("Pendulum-v1"), alpha=0.01, seed=0)
        >>> obs, info = env.reset(seed=0)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> info["terl_bonus_on"], reward == info["terl_raw_reward"]  # before the first update
        (False, True)
        >>> round(info["terl_bits"] * -0.6931471805599453, 6) == round(info["terl_log_q"], 6)
        True
        >>> for _ in range(1000):  # learning_starts transitions, then the model updates
        ...     obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        ...     if terminated or truncated:
        ...         _ = env.reset()
        >>> info["terl_bonus_on"], reward == info["terl_raw_reward"] + 0.01 * info["terl_log_q"]
        (True, True)
    """

    def __init__(
        self, env: gym.Env[Any, Any], config: TerlConfig | None = None, **settings: Any
    ) -> None:
        self.config = TerlConfig.with_settings(config, **settings)
        # Every setting by name, so that ``TrajectoryEntropyWrapper(env, **kwargs)`` rebuilds it.
        gym.utils.RecordConstructorArgs.__init__(self, **asdict(self.config))
        gym.Wrapper.__init__(self, env)
        self.trainer, self._flatten, self._normalize_action = make_trainer(
            env.observation_space, env.action_space, self.config
        )
        warn_if_normalized(env)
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
        if np.shape(action) != self._normalize_action.shape:  # the scored space's shape
            check_action_shape(action, self.action_space)
        normalized = self._normalize_action(action)
        action_ok = all_finite(normalized)
        obs, reward, terminated, truncated, info = self.env.step(action)
        raw_reward = float(reward)
        next_flat = self._flatten(obs)
        next_ok = all_finite(next_flat)
        alpha = self.trainer.alpha
        bonus_on = self.trainer.bonus_on  # none before the first update, by default

        skipped = self._skip_reason(next_ok, raw_reward, action_ok)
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
            bonus = alpha * log_q if bonus_on else 0.0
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
        self._prev_action = normalized if action_ok else self._zero_action
        self._episode_raw += raw_reward
        self._episode_shaped += shaped
        self._episode_length += 1

        info = dict(info)
        info[INFO_RAW_REWARD] = raw_reward
        info[INFO_LOG_Q] = log_q
        info[INFO_BONUS] = bonus
        info[INFO_BITS] = bits
        info[INFO_ALPHA] = alpha
        info[INFO_BONUS_ON] = bonus_on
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
            self.trainer.bonus_weight,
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

        The weights, the optimizers' moments, the update count and a learned alpha come from the
        file; the learning rates (``learning_rate``, ``alpha_lr``) stay this wrapper's config's.

        Raises:
            FileNotFoundError: If ``path`` does not exist.
            ValueError: If the file is no such checkpoint or was made for other spaces.
        """
        self.trainer.load(path)
        self._z = None

    # ------------------------------------------------------------------------------- helpers
    def _begin_episode(self, obs: Any) -> None:
        self._flat_obs = None if obs is None else self._flatten(obs)
        self._obs_ok = self._flat_obs is not None and all_finite(self._flat_obs)
        self._z = None
        self._prev_action = self._zero_action
        self._episode_raw = 0.0
        self._episode_shaped = 0.0
        self._episode_bits = 0.0
        self._episode_scored = 0
        self._episode_length = 0

    def _skip_reason(self, next_ok: bool, raw_reward: float, action_ok: bool) -> str | None:
        if not self._obs_ok:
            return SKIP_OBS_BEFORE
        if not next_ok:
            return SKIP_OBS_AFTER
        if not math.isfinite(raw_reward):
            return SKIP_REWARD
        if not action_ok:
            return SKIP_ACTION
        return None
