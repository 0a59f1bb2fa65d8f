"""Observation faults: Gaussian noise and dropped (zeroed or held) observation entries."""

from __future__ import annotations

from typing import Any, Literal, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from terl_wrappers.wrappers.perturbations._common import (
    _DROPPED_OBSERVATIONS_SALT,
    _OBSERVATION_NOISE_SALT,
    _noise_generator,
    _validate_sigma,
)
from terl_wrappers.wrappers.perturbations._faults import _Faults


# ----------------------------------------------------------------------------- observation noise
def _noisy_leaves(space: spaces.Space[Any]) -> bool:
    """Whether the space holds a floating-point Box that noise can be added to."""
    if isinstance(space, spaces.Box):
        return np.issubdtype(space.dtype, np.floating)
    if isinstance(space, spaces.Dict):
        return any(_noisy_leaves(s) for s in space.spaces.values())
    if isinstance(space, spaces.Tuple):
        return any(_noisy_leaves(s) for s in space.spaces)
    return False


class ObservationNoise(gym.ObservationWrapper[Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Adds Gaussian noise ``N(0, sigma^2)`` to every observation (reset and step).

    ``sigma`` is absolute, in the observation's own units (the paper's observation-noise
    strength: 0.02 to 0.10 on DMC and H1 states). Noise goes on a floating-point Box observation,
    or on each floating-point Box leaf of a Dict (or Tuple) observation; other leaves (discrete,
    integer) pass unchanged. Where a Box has finite bounds the noisy observation is clipped to
    them, so it stays in the observation space. The dtype is kept.

    Args:
        env: An environment whose observation space is, or holds, a floating-point Box.
        sigma: Standard deviation, finite and >= 0.
        seed: Seeds the noise; ``reset(seed=...)`` reseeds it. ``None``: fresh entropy.

    Raises:
        TypeError: If the observation space holds no floating-point Box or ``sigma`` is not a
            number.
        ValueError: If ``sigma`` is negative or not finite.

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from terl_wrappers import ObservationNoise
        >>> clean_env = gym.make("Pendulum-v1")
        >>> clean, _ = clean_env.reset(seed=0)
        >>> noisy, _ = ObservationNoise(gym.make("Pendulum-v1"), sigma=0.05).reset(seed=0)
        >>> noisy.dtype, bool(0 < np.abs(noisy - clean).max() < 0.05 * 6)
        (dtype('float32'), True)
    """

    def __init__(self, env: gym.Env[Any, Any], sigma: float, *, seed: int | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, sigma=sigma, seed=seed)
        gym.ObservationWrapper.__init__(self, env)
        self._sigma = _validate_sigma(sigma)
        if not _noisy_leaves(env.observation_space):
            raise TypeError(
                "ObservationNoise needs a floating-point Box observation space (or a Dict/Tuple "
                f"holding one), got {env.observation_space}"
            )
        self._rng = _noise_generator(seed, _OBSERVATION_NOISE_SALT)

    @property
    def sigma(self) -> float:
        """Noise standard deviation."""
        return self._sigma

    def _perturb(self, obs: Any, space: spaces.Space[Any]) -> Any:
        if isinstance(space, spaces.Box):
            if not np.issubdtype(space.dtype, np.floating):
                return obs
            value = np.asarray(obs, dtype=np.float64)
            noisy = value + self._sigma * self._rng.standard_normal(value.shape)
            low, high = space.low.astype(np.float64), space.high.astype(np.float64)
            if np.isfinite(low).any() or np.isfinite(high).any():
                noisy = np.clip(noisy, low, high)
            return noisy.astype(space.dtype)
        if isinstance(space, spaces.Dict):
            return {key: self._perturb(obs[key], sub) for key, sub in space.spaces.items()}
        if isinstance(space, spaces.Tuple):
            return tuple(self._perturb(o, sub) for o, sub in zip(obs, space.spaces, strict=True))
        return obs

    def observation(self, obs: Any) -> Any:
        """The observation with noise (draws from the wrapper's generator)."""
        return self._perturb(obs, self.env.observation_space)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the inner env (a given ``seed`` also reseeds the noise); noisy observation."""
        if seed is not None:
            self._rng = _noise_generator(seed, _OBSERVATION_NOISE_SALT)
        return super().reset(seed=seed, options=options)


# ------------------------------------------------------------------------ dropped observations
def _floating_boxes(space: spaces.Space[Any]) -> list[spaces.Box]:
    """The floating-point Box leaves of a space, in its order."""
    if isinstance(space, spaces.Box):
        return [space] if np.issubdtype(space.dtype, np.floating) else []
    if isinstance(space, spaces.Dict):
        return [box for sub in space.spaces.values() for box in _floating_boxes(sub)]
    if isinstance(space, spaces.Tuple):
        return [box for sub in space.spaces for box in _floating_boxes(sub)]
    return []


_FILLS = ("zero", "last")


class DroppedObservations(_Faults):
    """Drops observation entries: each is zeroed, or held at its last value, with a probability.

    At every step, each entry of the observation (``per_entry``, RWRL's rule) or the whole
    observation starts a drop with probability ``probability`` unless it is dropped already; a
    drop lasts ``steps`` steps, this one included. A dropped entry is replaced by 0 (``fill=
    "zero"``, RWRL's dropped observations; the nearest bound where 0 is outside a bounded Box),
    or holds the value this wrapper returned for it at the previous step (``fill="last"``,
    RWRL's stuck observations: a sensor that stops updating). The reset observation is never
    dropped: every episode starts with a clean reading (the one ``"last"`` holds first).

    Drops apply to a floating-point Box observation, or to each floating-point Box leaf of a
    Dict (or Tuple) observation; other leaves pass unchanged. The dtype is kept.

    Seeding: the drops come from the wrapper's own generator, seeded by ``seed`` and reseeded
    by ``reset(seed=...)``; a drop going on ends at a reset.

    Args:
        env: An environment whose observation space is, or holds, a floating-point Box.
        probability: The probability that a drop starts at a step, in [0, 1].
        steps: Steps a drop lasts, an int >= 1.
        fill: ``"zero"`` or ``"last"``: what a dropped entry shows.
        per_entry: Drop each entry on its own (else the whole observation at once).
        seed: Seeds the drops; ``reset(seed=...)`` reseeds them. ``None``: fresh entropy.

    Raises:
        TypeError: If the observation space holds no floating-point Box or an argument has the
            wrong type.
        ValueError: If ``probability`` is not in [0, 1], ``steps`` < 1 or ``fill`` is unknown.

    Attributes:
        last_mask: Where the last observation was dropped: a bool array shaped like it for a Box
            observation; for a Dict or Tuple, a dict or tuple of them (``None`` for the leaves
            that are not floating-point Boxes).

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from terl_wrappers import DroppedObservations
        >>> env = DroppedObservations(gym.make("Walker2d-v5"), probability=0.1, seed=2)
        >>> obs, _ = env.reset()
        >>> obs, *_ = env.step(np.zeros(6, dtype=np.float32))
        >>> env.last_mask.astype(int)
        array([0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0])
        >>> bool((obs[env.last_mask] == 0).all())
        True
    """

    _SALT = _DROPPED_OBSERVATIONS_SALT

    def __init__(
        self,
        env: gym.Env[Any, Any],
        probability: float,
        *,
        steps: int = 1,
        fill: Literal["zero", "last"] = "zero",
        per_entry: bool = True,
        seed: int | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, probability=probability, steps=steps, fill=fill, per_entry=per_entry, seed=seed
        )
        super().__init__(env, probability, steps=steps, per_entry=per_entry, seed=seed)
        if fill not in _FILLS:
            raise ValueError(f"fill must be one of {_FILLS}, got {fill!r}")
        self._fill = fill
        self._boxes = _floating_boxes(env.observation_space)
        if not self._boxes:
            raise TypeError(
                "DroppedObservations needs a floating-point Box observation space (or a "
                f"Dict/Tuple holding one), got {env.observation_space}"
            )
        self._zeros = [
            np.clip(np.zeros(box.shape), box.low, box.high).astype(box.dtype) for box in self._boxes
        ]
        self._start_episode()

    @property
    def fill(self) -> str:
        """What a dropped entry shows: ``"zero"`` or ``"last"``."""
        return self._fill

    def _start_episode(self) -> None:
        self._start_faults([box.shape for box in self._boxes])
        self._last: list[np.ndarray] = []
        self.last_mask: Any = None

    def _apply(
        self, obs: Any, space: spaces.Space[Any], masks: list[np.ndarray] | None, index: list[int]
    ) -> tuple[Any, Any]:
        """The observation with its drops (``masks`` None: none, a reset), and its mask."""
        if isinstance(space, spaces.Box):
            if not np.issubdtype(space.dtype, np.floating):
                return obs, None
            i = index[0]
            index[0] += 1
            value = np.array(obs, copy=True)
            mask = np.zeros(space.shape, dtype=bool) if masks is None else masks[i]
            if mask.any():
                fill = self._zeros[i] if self._fill == "zero" else self._last[i]
                value[mask] = fill[mask]
            if len(self._last) <= i:
                self._last.append(value.copy())
            else:
                self._last[i] = value.copy()
            return value, mask
        if isinstance(space, spaces.Dict):
            pairs = {k: self._apply(obs[k], s, masks, index) for k, s in space.spaces.items()}
            return {k: p[0] for k, p in pairs.items()}, {k: p[1] for k, p in pairs.items()}
        if isinstance(space, spaces.Tuple):
            pairs = [
                self._apply(o, s, masks, index) for o, s in zip(obs, space.spaces, strict=True)
            ]
            return tuple(p[0] for p in pairs), tuple(p[1] for p in pairs)
        return obs, None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the inner env (a given ``seed`` also reseeds the drops); a clean observation."""
        obs, info = super().reset(seed=seed, options=options)
        obs, self.last_mask = self._apply(obs, self.env.observation_space, None, [0])
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the inner env; the observation with its drops."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if not self._last:  # stepped before a reset: nothing to hold yet
            self._apply(obs, self.env.observation_space, None, [0])
        obs, self.last_mask = self._apply(obs, self.env.observation_space, self._draw_faults(), [0])
        return obs, reward, terminated, truncated, info
