"""Action faults: Gaussian noise, delays, dropped actions and stuck actions."""

from __future__ import annotations

from collections import deque
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from terl_wrappers.wrappers.perturbations._common import (
    _ACTION_NOISE_SALT,
    _DROPPED_ACTIONS_SALT,
    _STUCK_ACTIONS_SALT,
    _count,
    _noise_generator,
    _validate_sigma,
)
from terl_wrappers.wrappers.perturbations._faults import _Faults


# ---------------------------------------------------------------------------------- action noise
class ActionNoise(gym.ActionWrapper[Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Adds Gaussian noise to every action, relative to the action range, then clips to the bounds.

    The action sent to the inner env is ``clip(a + sigma * (high - low) / 2 * eps, low, high)``
    with ``eps ~ N(0, I)``, so ``sigma`` is the noise's standard deviation in units of the
    normalized ``[-1, 1]`` action the SAC actors output (the paper's action-noise strength:
    0.05 to 0.3). The noise actually added (after clipping) is in :attr:`last_noise`.

    Args:
        env: An environment with a Box action space with finite bounds.
        sigma: Standard deviation relative to half the action range, finite and >= 0.
        seed: Seeds the noise; ``reset(seed=...)`` reseeds it. ``None``: fresh entropy.

    Raises:
        TypeError: If the action space is not a Box or ``sigma`` is not a number.
        ValueError: If ``sigma`` is negative or not finite, or a bound is infinite.

    Attributes:
        last_noise: The noise added to the last action, after clipping, in the action's units
            (zeros before the first step).

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from terl_wrappers import ActionNoise
        >>> env = ActionNoise(gym.make("Pendulum-v1"), sigma=0.1)  # actions in [-2, 2]
        >>> _ = env.reset(seed=0)
        >>> _ = env.step(np.zeros(1, dtype=np.float32))
        >>> env.last_noise.shape, bool(np.abs(env.last_noise) < 2.0 * 0.1 * 6)
        ((1,), True)
    """

    def __init__(self, env: gym.Env[Any, Any], sigma: float, *, seed: int | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, sigma=sigma, seed=seed)
        gym.ActionWrapper.__init__(self, env)
        self._sigma = _validate_sigma(sigma)
        space = env.action_space
        if not isinstance(space, spaces.Box):
            raise TypeError(f"ActionNoise needs a Box action space, got {space}")
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError(
                f"ActionNoise scales the noise by the action range; bounds must be finite: {space}"
            )
        self._low, self._high = low, high
        self._half_range = (high - low) / 2
        self._rng = _noise_generator(seed, _ACTION_NOISE_SALT)
        self.last_noise = np.zeros(space.shape, dtype=np.float64)

    @property
    def sigma(self) -> float:
        """Noise standard deviation relative to half the action range."""
        return self._sigma

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the inner env; a given ``seed`` also reseeds the noise."""
        if seed is not None:
            self._rng = _noise_generator(seed, _ACTION_NOISE_SALT)
        return super().reset(seed=seed, options=options)

    def action(self, action: Any) -> np.ndarray:
        """The noisy, clipped action the inner env performs (draws from the wrapper's generator)."""
        clean = np.asarray(action, dtype=np.float64).reshape(self._low.shape)
        noise = self._rng.standard_normal(self._low.shape) * (self._sigma * self._half_range)
        noisy = np.clip(clean + noise, self._low, self._high)
        self.last_noise = noisy - clean
        return noisy.astype(self.env.action_space.dtype)


# ------------------------------------------------------------------------- delays and faults
def _box_actions(env: gym.Env[Any, Any], user: str) -> spaces.Box:
    space = env.action_space
    if not isinstance(space, spaces.Box):
        raise TypeError(f"{user} needs a Box action space, got {space}")
    return space


def _zero_action(space: spaces.Box) -> np.ndarray:
    """Zeros, clipped into the bounds of the action space (zeros for a range around 0)."""
    return np.clip(np.zeros(space.shape), space.low, space.high).astype(space.dtype)


def _as_action(action: Any, space: spaces.Box) -> np.ndarray:
    """A copy of the action in the action space's shape (a floating dtype kept)."""
    action = np.array(action, copy=True)
    if not np.issubdtype(action.dtype, np.floating):
        action = action.astype(space.dtype)
    return action.reshape(space.shape)


class ActionDelay(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Delays every action by ``steps`` control steps (RWRL's action delay).

    The action given at step ``t`` of an episode is the one the inner env performs at step
    ``t + steps``. For the first ``steps`` steps of every episode, before any given action is
    due, the inner env performs ``initial_action``: by default zeros (clipped into the action
    bounds when 0 is outside them), i.e. no torque on the torque-controlled walkers, and the
    middle of every joint's range on ``terl/H1Walk-v0``, whose actions are position targets.
    Actions still pending at a reset are discarded. ``steps = 0`` passes every action through
    unchanged. The delay is in control steps: 3 steps are 75 ms on dm_control's walker
    (25 ms control step), 24 ms on ``Walker2d-v5`` and 60 ms on ``terl/H1Walk-v0``.

    Args:
        env: An environment with a Box action space.
        steps: The delay in control steps, an int >= 0.
        initial_action: What the inner env performs before the first given action is due: an
            action of the action space; ``None``: zeros (clipped into the bounds).

    Raises:
        TypeError: If the action space is not a Box or ``steps`` is not an int.
        ValueError: If ``steps`` is negative or ``initial_action`` is not in the action space.

    Attributes:
        last_action: The action the inner env performed at the last step (``None`` before the
            first step of an episode).

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from terl_wrappers import ActionDelay
        >>> env = ActionDelay(gym.make("Walker2d-v5"), steps=2)
        >>> _ = env.reset(seed=0)
        >>> for t in (1, 2, 3, 4):
        ...     _ = env.step(np.full(6, t / 10, dtype=np.float32))
        ...     print(t, env.unwrapped.data.ctrl[0].round(2))
        1 0.0
        2 0.0
        3 0.1
        4 0.2
    """

    def __init__(
        self, env: gym.Env[Any, Any], steps: int, *, initial_action: Any | None = None
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            steps=steps,
            initial_action=None if initial_action is None else np.asarray(initial_action).tolist(),
        )
        gym.Wrapper.__init__(self, env)
        self._steps = _count("steps", steps, 0)
        space = _box_actions(env, "ActionDelay")
        if initial_action is None:
            initial = _zero_action(space)
        else:
            initial = np.asarray(initial_action, dtype=space.dtype)
            if initial.shape != space.shape or not space.contains(initial):
                raise ValueError(
                    f"initial_action must be an action of the action space {space}, got "
                    f"{initial_action!r}"
                )
        self._initial = initial
        self._pending: deque[np.ndarray] = deque()
        self._start_episode()

    @property
    def steps(self) -> int:
        """The delay in control steps."""
        return self._steps

    @property
    def initial_action(self) -> np.ndarray:
        """A copy of the action performed before the first given action is due."""
        return self._initial.copy()

    def _start_episode(self) -> None:
        self._pending = deque(self._initial.copy() for _ in range(self._steps))
        self.last_action: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the inner env; pending actions are discarded."""
        self._start_episode()
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Queue the action; step the inner env with the one given ``steps`` steps ago."""
        self._pending.append(_as_action(action, self.action_space))
        performed = self._pending.popleft()
        self.last_action = performed
        return self.env.step(performed)


class _ActionFault(_Faults):
    """Faults of the action (one leaf, the action space's Box): dropped or stuck actions."""

    def __init__(
        self,
        env: gym.Env[Any, Any],
        probability: float,
        *,
        steps: int = 1,
        per_entry: bool = False,
        seed: int | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, probability=probability, steps=steps, per_entry=per_entry, seed=seed
        )
        super().__init__(env, probability, steps=steps, per_entry=per_entry, seed=seed)
        self._space = _box_actions(env, type(self).__name__)
        self._start_episode()

    def _start_episode(self) -> None:
        self._start_faults([self._space.shape])
        self.last_action: np.ndarray | None = None
        self.last_mask = np.zeros(self._space.shape, dtype=bool)

    def _faulty(self) -> np.ndarray:
        """Draws this step's fault starts; the action entries under a fault now."""
        return self._draw_faults()[0]


class DroppedActions(_ActionFault):
    """Drops actions: with probability ``probability`` per step the action is replaced by zeros.

    A dropped action is replaced by zeros, not by an env-specific no-op: zeros are no torque on
    the torque-controlled walkers (dm_control's and Gymnasium's) and the middle of every joint's
    range on ``terl/H1Walk-v0``, whose actions are position targets. Where 0 is outside an
    entry's bounds, the nearest bound is used. A drop lasts ``steps`` steps (RWRL's dropped
    actions with ``actions_steps``); with ``per_entry`` each action entry is dropped on its own,
    as in RWRL, else the whole action is (a lost command).

    Seeding: the drops come from the wrapper's own generator, seeded by ``seed`` and reseeded
    by ``reset(seed=...)``; a drop going on ends at a reset.

    Args:
        env: An environment with a Box action space.
        probability: The probability that a drop starts at a step, in [0, 1].
        steps: Steps a drop lasts, an int >= 1.
        per_entry: Drop each action entry on its own (else the whole action).
        seed: Seeds the drops; ``reset(seed=...)`` reseeds them. ``None``: fresh entropy.

    Raises:
        TypeError: If the action space is not a Box or an argument has the wrong type.
        ValueError: If ``probability`` is not in [0, 1] or ``steps`` < 1.

    Attributes:
        last_action: The action the inner env performed at the last step (``None`` before the
            first step of an episode).
        last_mask: Which action entries were dropped at the last step.

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from terl_wrappers import DroppedActions
        >>> env = DroppedActions(gym.make("Walker2d-v5"), probability=0.3, seed=2)
        >>> _ = env.reset()
        >>> ctrl = []
        >>> for _ in range(6):
        ...     _ = env.step(np.full(6, 0.5, dtype=np.float32))
        ...     ctrl.append(float(env.unwrapped.data.ctrl[0]))
        >>> ctrl
        [0.5, 0.0, 0.0, 0.0, 0.5, 0.5]
    """

    _SALT = _DROPPED_ACTIONS_SALT

    def __init__(
        self,
        env: gym.Env[Any, Any],
        probability: float,
        *,
        steps: int = 1,
        per_entry: bool = False,
        seed: int | None = None,
    ) -> None:
        super().__init__(env, probability, steps=steps, per_entry=per_entry, seed=seed)
        self._zero = _zero_action(self._space)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the inner env with the action, its dropped entries replaced by zeros."""
        performed = _as_action(action, self._space)
        dropped = self._faulty()
        performed[dropped] = self._zero[dropped]
        self.last_action, self.last_mask = performed, dropped
        return self.env.step(performed)


class StuckActions(_ActionFault):
    """Sticks actions: with probability ``probability`` per step the previous action is repeated.

    While stuck, the inner env performs the action it performed at the previous step instead of
    the given one (an actuator that does not take new commands). A stick lasts ``steps`` steps;
    with ``per_entry`` each action entry sticks on its own (RWRL's stuck actions), else the whole
    action does (RWRL's repeated actions). At the first step of an episode there is no previous
    action: an entry that sticks there performs the given value.

    Seeding: the sticks come from the wrapper's own generator, seeded by ``seed`` and reseeded
    by ``reset(seed=...)``; a stick going on ends at a reset.

    Args:
        env: An environment with a Box action space.
        probability: The probability that a stick starts at a step, in [0, 1].
        steps: Steps a stick lasts, an int >= 1.
        per_entry: Stick each action entry on its own (else the whole action).
        seed: Seeds the sticks; ``reset(seed=...)`` reseeds them. ``None``: fresh entropy.

    Raises:
        TypeError: If the action space is not a Box or an argument has the wrong type.
        ValueError: If ``probability`` is not in [0, 1] or ``steps`` < 1.

    Attributes:
        last_action: The action the inner env performed at the last step (``None`` before the
            first step of an episode).
        last_mask: Which action entries were stuck at the last step.

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from terl_wrappers import StuckActions
        >>> env = StuckActions(gym.make("Walker2d-v5"), probability=0.3, seed=1)
        >>> _ = env.reset()
        >>> ctrl = []
        >>> for t in range(8):
        ...     _ = env.step(np.full(6, t / 10, dtype=np.float32))
        ...     ctrl.append(round(float(env.unwrapped.data.ctrl[0]), 2))
        >>> ctrl  # stuck at the third and the seventh step: the previous action again
        [0.0, 0.1, 0.1, 0.3, 0.4, 0.5, 0.5, 0.7]
    """

    _SALT = _STUCK_ACTIONS_SALT

    def _start_episode(self) -> None:
        super()._start_episode()
        self._previous: np.ndarray | None = None

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the inner env with the action, its stuck entries those of the previous step."""
        performed = _as_action(action, self._space)
        stuck = self._faulty()
        if self._previous is not None:
            performed[stuck] = self._previous[stuck]
        self._previous = performed.copy()
        self.last_action, self.last_mask = performed, stuck
        return self.env.step(performed)
