"""TERL's core: the bonus of each step, its training and the info entries, for every wrapper.

Each step TERL scores the transition ``(s_t, a_t, s_{t+1})`` with the encoder and action
predictor, ``log q(a_t | z_t, z_{t+1}, a_{t-1})``, pays ``alpha * log q`` on top of the reward,
skips a step it cannot score (:class:`SkipReason`), stores the scored transitions in the
:class:`~terl_wrappers.OnlineEntropyTrainer` that trains the model, and reports it all in the
step's ``info`` (:class:`InfoKey`) and, when an episode ends, in its episode entry
(:class:`EpisodeKey`). This module does that once for the three TERL wrappers, which only
translate their environment's conventions (autoreset, SB3's terminal observations, the layout of
``info``) into its calls:

- :class:`StepScorer`: one environment in Python scalars, the fast path of
  :class:`~terl_wrappers.TrajectoryEntropyWrapper` (NumPy's cost per call on one row would
  double its overhead);
- :class:`BatchScorer`: the rows of a vector environment, with one batched forward and at most
  one round of updates per step, for :class:`~terl_wrappers.TrajectoryEntropyVectorWrapper` and
  :class:`~terl_wrappers.integrations.sb3.TerlVecEnvWrapper`;
- :class:`ScorerControls`: what the wrappers let their users do with the scorer: set alpha,
  freeze the model, relabel stored transitions, save and load the model.

Example:
    >>> from terl_wrappers.scoring import InfoKey, SkipReason
    >>> InfoKey.BONUS == "terl_bonus", SkipReason.REWARD == "non-finite reward"
    (True, True)
"""

from __future__ import annotations

import math
import os
import warnings
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import replace
from enum import StrEnum
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from terl_wrappers import step_kernels
from terl_wrappers.entropy_model import LOG_2, TrajectoryEntropyModel
from terl_wrappers.online_trainer import OnlineEntropyTrainer, TerlConfig
from terl_wrappers.spaces import ActionNormalizer, ObservationFlattener


class _Name(StrEnum):
    """A string with a name: equal to, hashed like and printed as its value, so that ``info``
    prints as plain strings."""

    def __repr__(self) -> str:
        return repr(self.value)


class InfoKey(_Name):
    """The ``info`` keys of a TERL step. Each member is its string: ``info["terl_bonus"]`` and
    ``info[InfoKey.BONUS]`` are the same entry."""

    RAW_REWARD = "terl_raw_reward"
    """The inner environment's reward ``r_t``."""
    LOG_Q = "terl_log_q"
    """``log q(a_t | z_t, z_{t+1}, a_{t-1})`` in nats (NaN on a skipped step)."""
    BONUS = "terl_bonus"
    """The bonus ``alpha * log q`` added to the reward (0.0 on a skipped step)."""
    BITS = "terl_bits"
    """``-log2 q``, the step's bits (NaN on a skipped step)."""
    ALPHA = "terl_alpha"
    """The weight alpha the step's bonus used (it moves under ``target_bits``)."""
    BONUS_ON = "terl_bonus_on"
    """Whether the bonus was paid (``False`` before the model's first update, unless
    ``bonus_before_first_update``)."""
    SKIPPED = "terl_skipped"
    """``None``, or the :class:`SkipReason` why the step was neither scored nor trained on."""
    EPISODE = "terl_episode"
    """Set when an episode ends: its entry, with the :class:`EpisodeKey` fields."""


class EpisodeKey(_Name):
    """The fields of a finished episode's entry, ``info["terl_episode"]``."""

    RAW_RETURN = "raw_return"
    """The sum of the inner environment's rewards."""
    SHAPED_RETURN = "shaped_return"
    """The sum of the rewards TERL returned: raw plus the bonuses."""
    BITS_PER_STEP = "bits_per_step"
    """The mean ``-log2 q`` over the episode's scored steps."""
    LENGTH = "length"
    """The episode's steps, scored or not."""


class SkipReason(_Name):
    """Why a step was neither scored nor trained on (``info["terl_skipped"]``).

    In priority order: where several apply, the first is reported. Each member is its sentence,
    so ``info["terl_skipped"] == "non-finite reward"`` holds.
    """

    AUTORESET = "autoreset step: the sub-environment reset and ignored the action"
    """A vector env's ``NEXT_STEP`` reset step: the sub-environment ignored its action."""
    OBS_BEFORE = "non-finite observation before the step"
    OBS_AFTER = "non-finite observation after the step"
    REWARD = "non-finite reward"
    ACTION = "non-finite action"
    LOG_Q = "non-finite log q (an observation or action far outside what the model has seen)"
    """Found by scoring, so checked after the others pass."""


# The keys every step writes, as module globals: reading an enum member off its class costs
# about 90 ns in Python 3.11, a tenth of building the step's entries.
_RAW_REWARD, _LOG_Q, _BONUS, _BITS = InfoKey.RAW_REWARD, InfoKey.LOG_Q, InfoKey.BONUS, InfoKey.BITS
_ALPHA, _BONUS_ON, _SKIPPED = InfoKey.ALPHA, InfoKey.BONUS_ON, InfoKey.SKIPPED

#: The checks made before scoring, in :class:`SkipReason`'s order; see :func:`skip_reason`.
_CHECKED_BEFORE_SCORING = (
    SkipReason.AUTORESET,
    SkipReason.OBS_BEFORE,
    SkipReason.OBS_AFTER,
    SkipReason.REWARD,
    SkipReason.ACTION,
)


def skip_reason(
    stepped: bool, obs_ok: bool, next_ok: bool, reward_ok: bool, action_ok: bool
) -> SkipReason | None:
    """Why a step cannot be scored: its first failed check in :class:`SkipReason`'s order.

    Args:
        stepped: Whether the env stepped with the action (``False`` on an autoreset step).
        obs_ok: Whether the observation before the step is finite.
        next_ok: Whether the observation after it is finite.
        reward_ok: Whether the reward is finite.
        action_ok: Whether the (normalized) action is finite.

    Returns:
        The reason, or ``None`` if every check passed.

    Example:
        >>> skip_reason(True, True, False, False, True)
        'non-finite observation after the step'
    """
    passed = (stepped, obs_ok, next_ok, reward_ok, action_ok)
    for reason, ok in zip(_CHECKED_BEFORE_SCORING, passed, strict=True):
        if not ok:
            return reason
    return None


def skip_reasons(
    stepped: np.ndarray,
    obs_ok: np.ndarray,
    next_ok: np.ndarray,
    reward_ok: np.ndarray,
    action_ok: np.ndarray,
) -> np.ndarray:
    """:func:`skip_reason` of each row of boolean arrays, as an object array of ``None`` or
    :class:`SkipReason`.

    Example:
        >>> ok = np.ones(3, bool)
        >>> skip_reasons(ok, ok, np.array([True, False, False]), np.array([True, True, False]), ok)
        array([None, 'non-finite observation after the step',
               'non-finite observation after the step'], dtype=object)
    """
    skipped = np.full(len(stepped), None, dtype=object)
    passed = (stepped, obs_ok, next_ok, reward_ok, action_ok)
    checks = tuple(zip(_CHECKED_BEFORE_SCORING, passed, strict=True))
    for reason, ok in reversed(checks):  # a row's first failed check is written last
        skipped[~ok] = reason
    return skipped


def step_entries(
    raw_reward: Any,
    log_q: Any,
    bonus: Any,
    bits: Any,
    alpha: Any,
    bonus_on: Any,
    skipped: Any,
) -> dict[str, Any]:
    """A step's ``info`` entries: Python scalars for one env, arrays (one row per
    sub-environment) for a batch.

    Example:
        >>> step_entries(1.0, math.nan, 0.0, math.nan, 0.1, False, SkipReason.REWARD)[
        ...     "terl_skipped"] == "non-finite reward"
        True
    """
    return {
        _RAW_REWARD: raw_reward,
        _LOG_Q: log_q,
        _BONUS: bonus,
        _BITS: bits,
        _ALPHA: alpha,
        _BONUS_ON: bonus_on,
        _SKIPPED: skipped,
    }


def episode_entry(
    raw_return: Any, shaped_return: Any, bits_sum: Any, scored: Any, length: Any
) -> dict[str, Any]:
    """A finished episode's entry (``info["terl_episode"]``) from its sums, scalars or arrays.

    Args:
        raw_return: The sum of the inner rewards.
        shaped_return: The sum of the shaped rewards.
        bits_sum: The sum of the scored steps' bits.
        scored: How many steps were scored.
        length: How many steps the episode had.

    Example:
        >>> episode_entry(3.0, 2.5, 14.0, 2, 3)["bits_per_step"]
        np.float64(7.0)
    """
    return {
        EpisodeKey.RAW_RETURN: raw_return,
        EpisodeKey.SHAPED_RETURN: shaped_return,
        EpisodeKey.BITS_PER_STEP: bits_sum / np.maximum(scored, 1),
        EpisodeKey.LENGTH: length,
    }


def row_entries(entries: Mapping[str, Any], row: int | None = None) -> dict[str, Any]:
    """Entries as Python values (``float``, ``int``, ``bool``, ``None``, a reason), as a single
    env reports them: row ``row`` of batched entries, or scalar entries if ``row`` is ``None``.

    Example:
        >>> row_entries({"length": np.array([4, 7])}, 1)
        {'length': 7}
    """

    def plain(value: Any) -> Any:
        value = value if row is None else value[row]
        return value.item() if isinstance(value, np.generic) else value

    return {key: plain(value) for key, value in entries.items()}


# ------------------------------------------------------------------------- what a step needs
def check_action_shape(action: Any, space: gym.spaces.Box) -> None:
    """Raise ValueError unless ``action`` has the shape of ``space`` (before the env steps).

    NumPy would broadcast a ``(1,)`` action onto a 2-dimensional Box without a word.

    Example:
        >>> check_action_shape(np.zeros(1), gym.spaces.Box(-1, 1, (2,)))
        Traceback (most recent call last):
        ...
        ValueError: action of shape (1,) for an action space of shape (2,)
    """
    shape = np.shape(action)
    if shape != space.shape:
        raise ValueError(f"action of shape {shape} for an action space of shape {space.shape}")


def all_finite(x: np.ndarray) -> bool:
    """``bool(np.isfinite(x).all())``; one compiled loop for a 1-D float array."""
    if x.ndim == 1 and (x.dtype == np.float32 or x.dtype == np.float64):
        return step_kernels.all_finite(x)
    return bool(np.isfinite(x).all())


def scored_action_space(action_space: gym.Space[Any], config: TerlConfig) -> gym.spaces.Box:
    """The Box whose bounds TERL normalizes actions by: the env's, or ``action_bounds``.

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
    Call it from the wrapper's ``__init__``: the warning names the line that built the wrapper.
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


# ---------------------------------------------------------------------------------- scorers
class Scorer(ABC):
    """The model, its trainer and the conversions of observations and actions that
    :class:`StepScorer` and :class:`BatchScorer` share.

    ``config.train_every`` counts steps of the (vector) env: the trainer gets
    ``train_every * num_envs`` pooled transitions.

    Args:
        observation_space: A single environment's observation space.
        action_space: A single environment's action space; a Box.
        config: The settings.
        num_envs: The rows scored per step.

    Raises:
        TypeError: If the action space is not a Box or the observations cannot be flattened.
        ValueError: If the action space has an infinite bound and ``config.action_bounds`` is
            not given (:func:`scored_action_space`).

    Attributes:
        trainer: The model, its optimizer, the replay and alpha.
        flatten: Flattens one observation (``flatten(obs)``) or a batch (``flatten.batch``).
        normalize: Maps actions onto ``[-1, 1]`` (``normalize(action)``, ``normalize.batch``).
        frozen: Whether the scored transitions are neither stored nor trained on.
    """

    def __init__(
        self,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        config: TerlConfig,
        num_envs: int = 1,
    ) -> None:
        self.normalize = ActionNormalizer(scored_action_space(action_space, config))
        self.flatten = ObservationFlattener(observation_space, config.observation_keys)
        self.trainer = OnlineEntropyTrainer(
            config.model_config(obs_dim=self.flatten.dim, action_dim=self.normalize.dim),
            replace(config, train_every=config.train_every * num_envs),
        )
        self.frozen = False

    @abstractmethod
    def invalidate_latents(self) -> None:
        """Forget the cached latents ``z`` (after the weights changed outside a step)."""


class StepScorer(Scorer):
    """One environment's TERL state, scored and trained on in Python scalars.

    Holds the flat observation the next step starts from, its cached latent ``z``, the previous
    normalized action (zero at an episode's first step) and the episode's sums. :meth:`step`
    scores a transition, stores it in the trainer (unless frozen, or skipped) and advances;
    when the episode ends the scorer waits for :meth:`begin`, so that no transition crosses it.

    Args:
        observation_space: The environment's observation space.
        action_space: Its action space; a Box.
        config: The settings.

    Raises:
        TypeError: If the action space is not a Box or the observations cannot be flattened.
        ValueError: If the action space has an infinite bound and ``config.action_bounds`` is
            not given.

    Example:
        >>> import gymnasium as gym
        >>> from terl_wrappers.online_trainer import TerlConfig
        >>> env = gym.make("Pendulum-v1")
        >>> scorer = StepScorer(env.observation_space, env.action_space, TerlConfig(alpha=0.1))
        >>> obs, _ = env.reset(seed=0)
        >>> scorer.begin(obs)
        >>> action = env.action_space.sample()
        >>> obs, reward, terminated, truncated, _ = env.step(action)
        >>> shaped, entries = scorer.step(scorer.normalize(action), obs, float(reward), False)
        >>> entries[InfoKey.BONUS_ON], shaped == entries[InfoKey.RAW_REWARD]  # no update yet
        (False, True)
        >>> entries[InfoKey.BITS] == -entries[InfoKey.LOG_Q] / math.log(2)
        True
    """

    def __init__(
        self, observation_space: gym.Space[Any], action_space: gym.Space[Any], config: TerlConfig
    ) -> None:
        super().__init__(observation_space, action_space, config)
        self._zero_action = np.zeros(self.normalize.dim, dtype=np.float32)
        self.begin(None)

    @property
    def in_episode(self) -> bool:
        """Whether an episode is under way: :meth:`begin` was called and no step ended it."""
        return self._flat_obs is not None

    @property
    def episode_length(self) -> int:
        """Steps of the current (or just finished) episode."""
        return self._episode_length

    def begin(self, obs: Any) -> None:
        """Start an episode at ``obs`` (with a zero previous action), or none if ``None``."""
        self._flat_obs = None if obs is None else self.flatten(obs)
        self._obs_ok = self._flat_obs is not None and all_finite(self._flat_obs)
        self._z = None
        self._prev_action = self._zero_action
        self._episode_raw = 0.0
        self._episode_shaped = 0.0
        self._episode_bits = 0.0
        self._episode_scored = 0
        self._episode_length = 0

    def invalidate_latents(self) -> None:
        """Forget the cached latent ``z`` (after the weights changed outside :meth:`step`)."""
        self._z = None

    def step(
        self, action: np.ndarray, next_obs: Any, raw_reward: float, episode_over: bool
    ) -> tuple[float, dict[str, Any]]:
        """Score the transition from the current observation, store it unless frozen, advance.

        Call it only :attr:`in_episode`.

        Args:
            action: The normalized action (:attr:`normalize` of the action the env took).
            next_obs: The observation after the step, as the env returned it.
            raw_reward: The env's reward.
            episode_over: Whether the step terminated or truncated the episode; then the
                entries hold the episode's and the scorer waits for :meth:`begin`.

        Returns:
            The shaped reward ``r + alpha * log q`` (``r`` on a skipped step and before the
            model's first update), and the step's ``info`` entries (:func:`step_entries`, with
            :data:`InfoKey.EPISODE` when the episode ended).
        """
        trainer = self.trainer
        action_ok = all_finite(action)
        next_flat = self.flatten(next_obs)
        next_ok = all_finite(next_flat)
        reward_ok = math.isfinite(raw_reward)
        alpha = trainer.alpha  # the weight of this step's bonus (an update may move it)
        bonus_on = trainer.bonus_on  # none before the first update, by default

        log_q = bits = math.nan
        bonus = 0.0
        skipped = None
        if self._obs_ok and next_ok and reward_ok and action_ok:
            model = trainer.numpy_model
            if self._z is None:
                self._z = model.encode(self._flat_obs)
            next_z = model.encode(next_flat)
            log_q = model.log_prob(self._z, action, next_z, self._prev_action)
            if not math.isfinite(log_q):
                skipped, log_q = SkipReason.LOG_Q, math.nan
        else:
            skipped = skip_reason(True, self._obs_ok, next_ok, reward_ok, action_ok)
        if skipped is None:
            bonus = alpha * log_q if bonus_on else 0.0
            bits = -log_q / LOG_2
            if not self.frozen and trainer.add(
                self._flat_obs, action, next_flat, self._prev_action
            ):
                next_z = None  # weights changed: re-encode s_{t+1} with them next step
            self._z = next_z
            self._episode_bits += bits
            self._episode_scored += 1
        else:
            self._z = None

        shaped = raw_reward + bonus
        self._flat_obs, self._obs_ok = next_flat, next_ok
        self._prev_action = action if action_ok else self._zero_action
        self._episode_raw += raw_reward
        self._episode_shaped += shaped
        self._episode_length += 1
        entries = step_entries(raw_reward, log_q, bonus, bits, alpha, bonus_on, skipped)
        if episode_over:
            entries[InfoKey.EPISODE] = row_entries(
                episode_entry(
                    self._episode_raw,
                    self._episode_shaped,
                    self._episode_bits,
                    self._episode_scored,
                    self._episode_length,
                )
            )
            self._flat_obs = None  # no transition may cross the episode's end
        return shaped, entries


class BatchScorer(Scorer):
    """Per-row TERL state with one batched forward and at most one round of updates per step.

    Holds, for each of ``num_envs`` rows, the flat observation the next step starts from, its
    cached latent ``z``, the previous normalized action and the episode's sums. :meth:`step`
    scores all rows with one encoder pass (the new observations plus any stale cached rows) and
    one predictor pass, stores the scorable rows' transitions in the shared trainer, and
    advances the rows that stepped. The caller decides, from its autoreset convention, which
    rows stepped and when a row starts a new episode (:meth:`begin`). Per row the results are
    :class:`StepScorer`'s, up to the last bits of the batched products.

    Args:
        observation_space: A single sub-environment's observation space.
        action_space: A single sub-environment's action space; a Box.
        config: The settings (``train_every`` in vector steps).
        num_envs: Rows.

    Raises:
        TypeError: If the action space is not a Box or the observations cannot be flattened.
        ValueError: If the action space has an infinite bound and ``config.action_bounds`` is
            not given.

    Attributes:
        num_envs: Rows.
        started: Whether :meth:`begin` was called.

    Example:
        >>> import gymnasium as gym
        >>> from terl_wrappers.online_trainer import TerlConfig
        >>> envs = gym.make_vec("Pendulum-v1", num_envs=2, vectorization_mode="sync")
        >>> scorer = BatchScorer(
        ...     envs.single_observation_space, envs.single_action_space, TerlConfig(), 2
        ... )
        >>> obs, _ = envs.reset(seed=0)
        >>> scorer.begin(scorer.flatten.batch(obs, 2))
        >>> actions = envs.action_space.sample()
        >>> obs, rewards, *_ = envs.step(actions)
        >>> shaped, entries = scorer.step(
        ...     scorer.normalize.batch(actions), scorer.flatten.batch(obs, 2), rewards
        ... )
        >>> entries[InfoKey.LOG_Q].shape, entries[InfoKey.SKIPPED].tolist()
        ((2,), [None, None])
    """

    def __init__(
        self,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        config: TerlConfig,
        num_envs: int,
    ) -> None:
        super().__init__(observation_space, action_space, config, num_envs)
        self.num_envs = num_envs
        n, obs_dim, act_dim = num_envs, self.flatten.dim, self.normalize.dim
        self._flat_obs = np.zeros((n, obs_dim), dtype=np.float32)
        self._obs_ok = np.zeros(n, dtype=bool)
        self._z = np.zeros((n, self.trainer.model_config.latent_dim), dtype=np.float32)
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
        """Forget the cached latents ``z`` (after the weights changed outside :meth:`step`)."""
        self._z_ok[:] = False

    def step(
        self,
        action: np.ndarray,
        next_flat: np.ndarray,
        raw_reward: np.ndarray,
        stepped: np.ndarray | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Score and (unless frozen) store one vector step's transitions.

        Args:
            action: Normalized actions, ``(num_envs, action_dim)``.
            next_flat: Flat observations after the step, ``(num_envs, obs_dim)``; for a row
                whose episode ended, its final observation (not the reset one).
            raw_reward: The inner rewards, float64 ``(num_envs,)``.
            stepped: Boolean mask of the rows whose sub-environment stepped with its action
                (default: all); the others are reported as :data:`SkipReason.AUTORESET` and
                keep their state.

        Returns:
            The shaped rewards ``r + alpha * log q`` (float64), and the step's ``info`` entries
            as arrays of ``num_envs`` (:func:`step_entries`; ``terl_skipped`` an object array).
        """
        n = self.num_envs
        stepped = np.ones(n, dtype=bool) if stepped is None else stepped
        next_ok = np.isfinite(next_flat).all(axis=1)
        action_ok = np.isfinite(action).all(axis=1)
        reward_ok = np.isfinite(raw_reward)
        scorable = stepped & self._obs_ok & next_ok & reward_ok & action_ok
        if scorable.all():
            skipped = np.full(n, None, dtype=object)
        else:
            skipped = skip_reasons(stepped, self._obs_ok, next_ok, reward_ok, action_ok)

        alpha = self.trainer.alpha  # the weight of this step's bonus (updates may move it)
        bonus_on = self.trainer.bonus_on  # none before the first update, by default
        model = self.trainer.numpy_model
        stale = np.flatnonzero(scorable & ~self._z_ok)
        encoder_input = next_flat if next_ok.all() else np.where(next_ok[:, None], next_flat, 0.0)
        if stale.size:
            encoder_input = np.concatenate((self._flat_obs[stale], encoder_input))
        latents = model.encode_batch(encoder_input)
        self._z[stale] = latents[: stale.size]
        next_z = latents[stale.size :]

        log_q = np.full(n, np.nan)
        bonus = np.zeros(n)
        updated = False
        rows = np.flatnonzero(scorable)
        if rows.size:
            log_q[rows] = model.log_prob_batch(
                self._z[rows], action[rows], next_z[rows], self._prev_action[rows]
            )
            finite = np.isfinite(log_q)
            if not finite[rows].all():
                bad = rows[~finite[rows]]
                log_q[bad], skipped[bad], scorable[bad] = np.nan, SkipReason.LOG_Q, False
                rows = np.flatnonzero(scorable)
            if bonus_on:
                bonus[rows] = alpha * log_q[rows]
            row_action, row_prev = action[rows], self._prev_action[rows]
            if not self.frozen and rows.size:
                updated = self.trainer.add_batch(
                    self._flat_obs[rows], row_action, next_flat[rows], row_prev
                )
        bits = -log_q / LOG_2
        shaped = raw_reward + bonus

        self._flat_obs[stepped] = next_flat[stepped]
        self._obs_ok[stepped] = next_ok[stepped]
        self._z[stepped] = next_z[stepped]
        self._z_ok[stepped] = next_ok[stepped]
        if updated:
            self._z_ok[:] = False  # weights changed: re-encode with them next step
        self._prev_action[stepped] = np.where(action_ok[stepped, None], action[stepped], 0.0)
        self._raw_return[stepped] += raw_reward[stepped]
        self._shaped_return[stepped] += shaped[stepped]
        self._bits_sum[scorable] += bits[scorable]
        self._scored += scorable
        self._length += stepped
        entries = step_entries(
            raw_reward, log_q, bonus, bits, np.full(n, alpha), np.full(n, bonus_on), skipped
        )
        return shaped, entries

    def episode_entries(self) -> dict[str, np.ndarray]:
        """Each row's current episode as :func:`episode_entry` gives it, in arrays."""
        return episode_entry(
            self._raw_return.copy(),
            self._shaped_return.copy(),
            self._bits_sum,
            self._scored,
            self._length.copy(),
        )


# ---------------------------------------------------------------------------------- controls
class ScorerControls:
    """What every TERL wrapper lets its user do with its scorer: read and set alpha, freeze the
    model, relabel stored transitions, save and load the model.

    A mixin: the wrapper sets ``self._scorer`` (a :class:`StepScorer` or :class:`BatchScorer`).
    """

    _scorer: Scorer

    @property
    def trainer(self) -> OnlineEntropyTrainer:
        """The :class:`~terl_wrappers.OnlineEntropyTrainer` that holds the model, its optimizer
        and the replay (``trainer.num_updates``, ``trainer.last_loss``)."""
        return self._scorer.trainer

    @property
    def alpha(self) -> float:
        """Weight of the bonus; may be changed between steps (e.g. by an alpha schedule).

        Under ``target_bits`` it moves by itself after every model update.
        """
        return self._scorer.trainer.alpha

    @alpha.setter
    def alpha(self, value: float) -> None:
        self._scorer.trainer.alpha = value

    @property
    def target_bits(self) -> float | None:
        """The bits per step alpha holds by dual ascent, or ``None`` for a fixed alpha."""
        return self._scorer.trainer.target_bits

    @property
    def model(self) -> TrajectoryEntropyModel:
        """The encoder and action predictor being trained (one for all sub-environments of a
        vector env)."""
        return self._scorer.trainer.model

    @property
    def frozen(self) -> bool:
        """Whether the model is frozen (no storing, no training)."""
        return self._scorer.frozen

    def freeze(self) -> None:
        """Stop storing transitions and training; rewards become deterministic."""
        self._scorer.frozen = True

    def unfreeze(self) -> None:
        """Resume storing transitions and training."""
        self._scorer.frozen = False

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
        """``alpha * log q(a_t | e(s_t), e(s_{t+1}), a_{t-1})`` of ``B`` stored transitions,
        with the current model.

        For off-policy agents that keep their own replay: the paper recomputes
        ``r* = r + alpha * log q`` at update time, on the sampled batch, since the bonus stored
        with a transition came from an older model. Add this to the stored raw rewards
        (``info["terl_raw_reward"]``). The batch runs through the torch model, on its device.

        Args:
            obs: Observations ``s_t`` as one environment returns them, batched (``(B, *shape)``,
                or a dict of such arrays for Dict spaces).
            action: Actions ``a_t``, ``(B, *action_shape)``.
            next_obs: Observations ``s_{t+1}`` (the final observation of an episode, not the
                reset one), batched like ``obs``.
            prev_action: Actions ``a_{t-1}``, like ``action``; ignored where ``episode_start``.
                A non-finite previous action counts as zero, as during collection.
            episode_start: Optional boolean mask ``(B,)``: rows that are the first step of an
                episode get a zero previous action, as during collection.
            normalized_actions: Whether ``action`` and ``prev_action`` are already on
                ``[-1, 1]`` (as Stable-Baselines3's replay buffers store Box actions) instead of
                in the action space's units.

        Returns:
            The bonus per row, float64 ``(B,)``; ``0.0`` where an input is not finite (such steps
            are not scored during collection either), and before the model's first update unless
            ``bonus_before_first_update``.

        Raises:
            ValueError: If the batch sizes or action sizes disagree.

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
        scorer = self._scorer
        normalize = scorer.normalize
        actions = np.asarray(action, dtype=np.float32)
        batch_size = len(actions)
        if normalized_actions:
            a = actions.reshape(batch_size, -1)
            prev = np.asarray(prev_action, dtype=np.float32).reshape(batch_size, -1)
        else:
            a = normalize.batch(actions)
            prev = normalize.batch(prev_action)
        if a.shape[1] != normalize.dim or prev.shape != a.shape:
            raise ValueError(
                f"expected actions and previous actions of shape ({batch_size}, "
                f"{normalize.dim}), got {a.shape} and {prev.shape}"
            )
        if episode_start is not None:
            start = np.asarray(episode_start, dtype=bool).reshape(-1)
            if start.shape != (batch_size,):
                raise ValueError(
                    f"episode_start must have shape ({batch_size},), got {start.shape}"
                )
            prev = np.where(start[:, None], np.float32(0.0), prev)
        prev = np.where(np.isfinite(prev).all(axis=1, keepdims=True), prev, np.float32(0.0))
        flat = scorer.flatten.batch(obs, batch_size)
        next_flat = scorer.flatten.batch(next_obs, batch_size)
        ok = (
            np.isfinite(flat).all(axis=1)
            & np.isfinite(next_flat).all(axis=1)
            & np.isfinite(a).all(axis=1)
        )
        bonus = np.zeros(batch_size, dtype=np.float64)
        if ok.any():
            if not ok.all():
                flat, next_flat, a, prev = flat[ok], next_flat[ok], a[ok], prev[ok]
            model = scorer.trainer.model
            device = next(model.parameters()).device
            with torch.no_grad():
                log_q = model.log_prob(
                    *(
                        torch.from_numpy(np.ascontiguousarray(x)).to(device)
                        for x in (flat, a, next_flat, prev)
                    )
                )
            weight = scorer.trainer.bonus_weight
            bonus[ok] = weight * log_q.cpu().numpy().astype(np.float64)
        return bonus

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the model and its optimizer to ``path`` atomically (the replay is not saved).

        Every TERL wrapper writes and reads the same format: a
        :class:`~terl_wrappers.TrajectoryEntropyWrapper`,
        :class:`~terl_wrappers.TrajectoryEntropyVectorWrapper` or
        :class:`~terl_wrappers.integrations.sb3.TerlVecEnvWrapper` on the same spaces and model
        settings loads it.
        """
        return self._scorer.trainer.save(path)

    def load(self, path: str | os.PathLike[str]) -> None:
        """Load a file written by :meth:`save` for the same spaces and model settings.

        The weights, the optimizers' moments, the update count and a learned alpha come from the
        file; the learning rates (``learning_rate``, ``alpha_lr``) stay this wrapper's config's.

        Raises:
            FileNotFoundError: If ``path`` does not exist.
            ValueError: If the file is no such checkpoint or was made for other spaces.
        """
        self._scorer.trainer.load(path)
        self._scorer.invalidate_latents()
