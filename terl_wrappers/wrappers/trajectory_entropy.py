"""The algorithm-agnostic TERL reward wrapper (its scoring is :mod:`terl_wrappers.scoring`'s)."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from terl_wrappers.online_trainer import TerlConfig
from terl_wrappers.scoring import ScorerControls, StepScorer, check_action_shape, warn_if_normalized


class TrajectoryEntropyWrapper(
    ScorerControls, gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs
):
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

    ``info`` of every step holds the entries that :class:`~terl_wrappers.scoring.InfoKey`
    names: ``terl_raw_reward``, ``terl_log_q`` (nats), ``terl_bonus``, ``terl_bits``,
    ``terl_alpha``, ``terl_bonus_on`` and ``terl_skipped`` (``None``, or the
    :class:`~terl_wrappers.scoring.SkipReason` why a step was neither scored nor trained on, e.g.
    a non-finite observation from the inner env). At the end of an episode ``terl_episode`` holds
    ``raw_return``, ``shaped_return``, ``bits_per_step`` and ``length``
    (:class:`~terl_wrappers.scoring.EpisodeKey`); the next step needs a ``reset()``.

    Warm-up: no bonus is paid until the model's first update (``learning_starts``
    transitions): an untrained predictor scores any action at 50-90 bits per step, and its
    ``log q`` would only add noise to the agent's first rewards. ``log q`` and the bits are
    measured from the first step, and ``terl_bonus_on`` says whether the bonus was paid;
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
        self._scorer = StepScorer(env.observation_space, env.action_space, self.config)
        warn_if_normalized(env)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the inner env and start a new action history (previous action = zeros)."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._scorer.begin(obs)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the inner env and return ``r + alpha * log q`` as a Python float."""
        scorer = self._scorer
        if not scorer.in_episode:
            raise gym.error.ResetNeeded(
                "the episode ended (terminated or truncated): call reset() before step()"
                if scorer.episode_length
                else "call reset() before step()"
            )
        if np.shape(action) != scorer.normalize.shape:  # the scored space's shape
            check_action_shape(action, self.action_space)
        normalized = scorer.normalize(action)
        obs, reward, terminated, truncated, info = self.env.step(action)
        terminated, truncated = bool(terminated), bool(truncated)
        shaped, entries = scorer.step(normalized, obs, float(reward), terminated or truncated)
        return obs, shaped, terminated, truncated, {**info, **entries}
