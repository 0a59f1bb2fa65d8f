"""Fast flattening of observations, and the scaling of actions between a Box and ``[-1, 1]``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class ObservationFlattener:
    """Turns observations of a space into flat float32 vectors, as the encoder reads them.

    Box and Dict-of-Box spaces (DMC through Shimmy) take a fast path; every other space that
    Gymnasium can flatten to a Box (Discrete, Tuple, nested Dict, ...) goes through
    :func:`gymnasium.spaces.flatten`.

    Args:
        space: The observation space.
        keys: For a Dict space, the keys to use, in this order (default: all, in the space's order).

    Raises:
        TypeError: If the space cannot be flattened to a Box.
        KeyError: If a requested key is not in the Dict space.
    """

    def __init__(self, space: gym.Space[Any], keys: tuple[str, ...] | None = None) -> None:
        if keys is not None:
            if not isinstance(space, spaces.Dict):
                raise TypeError(f"observation keys need a Dict observation space, got {space}")
            missing = [k for k in keys if k not in space.spaces]
            if missing:
                raise KeyError(f"observation keys {missing} not in {list(space.spaces)}")
            space = spaces.Dict({k: space.spaces[k] for k in keys})
        try:
            flat = spaces.flatten_space(space)
        except NotImplementedError as err:
            raise TypeError(
                f"observation space {space} cannot be flattened into a vector: {err}"
            ) from err
        if not isinstance(flat, spaces.Box):
            raise TypeError(
                f"observation space {space} cannot be flattened into a fixed-size vector "
                f"(it flattens to {flat}); the encoder needs fixed-size vector observations"
            )
        self.space = space
        self.dim = int(flat.shape[0])
        self._box_keys: tuple[str, ...] | None = None
        if isinstance(space, spaces.Dict) and all(
            isinstance(s, spaces.Box) for s in space.spaces.values()
        ):
            self._box_keys = tuple(space.spaces)

    def __call__(self, obs: Any) -> np.ndarray:
        """The observation as a contiguous float32 vector of length :attr:`dim`."""
        if isinstance(self.space, spaces.Box):
            return np.asarray(obs, dtype=np.float32).reshape(-1)
        if self._box_keys is not None:
            return np.concatenate(
                [np.asarray(obs[k], dtype=np.float32).reshape(-1) for k in self._box_keys]
            )
        return np.asarray(spaces.flatten(self.space, obs), dtype=np.float32)

    def batch(self, obs: Any, batch_size: int) -> np.ndarray:
        """A batch of observations (stacked as vector envs return them) as ``(B, dim)`` float32.

        Args:
            obs: For a Box space an array ``(B, *shape)``; for a Dict of Box a dict of such
                arrays; for other spaces a batch as :func:`gymnasium.vector.utils.concatenate`
                builds it.
            batch_size: ``B``, the number of observations in the batch.

        Example:
            >>> import numpy as np
            >>> from gymnasium import spaces
            >>> space = spaces.Dict({"a": spaces.Box(-1, 1, (2,)), "b": spaces.Box(-1, 1, (1,))})
            >>> ObservationFlattener(space).batch({"a": np.ones((3, 2)), "b": np.zeros((3, 1))}, 3)
            array([[1., 1., 0.],
                   [1., 1., 0.],
                   [1., 1., 0.]], dtype=float32)
        """
        if isinstance(self.space, spaces.Box):
            return np.asarray(obs, dtype=np.float32).reshape(batch_size, self.dim)
        if self._box_keys is not None:
            return np.concatenate(
                [
                    np.asarray(obs[k], dtype=np.float32).reshape(batch_size, -1)
                    for k in self._box_keys
                ],
                axis=1,
            )
        items = gym.vector.utils.iterate(gym.vector.utils.batch_space(self.space, batch_size), obs)
        return np.stack([self(item) for item in items])


class ActionNormalizer:
    """Maps actions of a Box space onto ``[-1, 1]`` per dimension and back.

    The one action scaling of the package: the wrapper normalizes the actions it scores
    (:meth:`__call__`, :meth:`batch`), the training scripts map their policies' ``[-1, 1]``
    actions onto the env's bounds (:meth:`to_env`) and normalize recorded ones
    (:meth:`to_normalized`). Normalized actions are clipped to ``[-1, 1]``; a dimension with an
    infinite bound, or with a single admissible value, cannot be rescaled and passes through
    unchanged (unclipped).

    Args:
        space: The action space; must be a :class:`gymnasium.spaces.Box`.
        require_bounds: Refuse a space with an infinite bound. A policy squashed by tanh needs
            this: its ``[-1, 1]`` cannot be mapped onto an infinite range.

    Raises:
        TypeError: If the space is not a Box.
        ValueError: If ``require_bounds`` and a bound is infinite.

    Attributes:
        dim: Number of action values (the product of the space's shape).
        shape: The action space's shape, which :meth:`to_env` returns.
        dtype: The action space's dtype, which :meth:`to_env` returns.

    Example:
        >>> import numpy as np
        >>> from gymnasium.spaces import Box
        >>> space = Box(np.array([0.0, -2.0]), np.array([1.0, 2.0]), dtype=np.float64)
        >>> normalize = ActionNormalizer(space)
        >>> normalize(np.array([0.75, -2.0]))
        array([ 0.5, -1. ], dtype=float32)
        >>> normalize.to_env(np.array([0.5, -1.0]))
        array([ 0.75, -2.  ])
    """

    def __init__(self, space: gym.Space[Any], *, require_bounds: bool = False) -> None:
        if not isinstance(space, spaces.Box):
            raise TypeError(f"continuous actions need a Box action space, got {space}")
        low = space.low.astype(np.float64).reshape(-1)
        high = space.high.astype(np.float64).reshape(-1)
        finite = np.isfinite(low) & np.isfinite(high)
        if require_bounds and not finite.all():
            raise ValueError(f"a tanh-squashed policy needs finite bounds, got {space}")
        self.dim = int(low.shape[0])
        self.shape = space.shape
        self.dtype = space.dtype
        # Infinite bounds count as 0 (no inf - inf): those dimensions pass through.
        low, high = np.where(finite, low, 0.0), np.where(finite, high, 0.0)
        # float64 for to_env and to_normalized; a dimension with a single admissible value has
        # half range 0, so to_env maps every action onto that value.
        self._center64 = (high + low) / 2.0
        self._half_range64 = np.where(finite, (high - low) / 2.0, 1.0)
        # float32, the inverse precomputed, for the wrapper's per-step normalization.
        self._bounded = finite & (high > low)
        self._all_bounded = bool(self._bounded.all())
        half_range = np.where(self._bounded, self._half_range64, 1.0)
        self._center = np.where(self._bounded, self._center64, 0.0).astype(np.float32)
        self._inv_half_range = (1.0 / half_range).astype(np.float32)
        self._one = np.ones(self.dim, np.float32)
        self._minus_one = -self._one
        # Bounds [-1, 1] (DMC's): (x - 0) * 1 is x, bit for bit, so __call__ only copies and clips.
        self._unit = self._all_bounded and bool((self._center == 0).all())
        self._unit = self._unit and bool((self._inv_half_range == 1).all())

    def __call__(self, action: Any) -> np.ndarray:
        """The action as a float32 vector in ``[-1, 1]`` (bounded dimensions)."""
        if self._unit:
            return self._clip(np.array(action, dtype=np.float32).reshape(-1))
        scaled = np.asarray(action, dtype=np.float32).reshape(-1) - self._center
        return self._clip(np.multiply(scaled, self._inv_half_range, out=scaled))

    def batch(self, actions: Any) -> np.ndarray:
        """A batch of actions ``(B, *shape)`` as float32 rows ``(B, dim)`` in ``[-1, 1]``."""
        flat = np.asarray(actions, dtype=np.float32).reshape(-1, self.dim)
        return self._clip((flat - self._center) * self._inv_half_range)

    def to_normalized(self, action: Any) -> np.ndarray:
        """The env's action as a float32 vector in ``[-1, 1]`` (bounded dimensions).

        Computed in float64, as the scripts score recorded actions; :meth:`__call__`, the
        wrapper's per-step map, computes the same in float32 (it can differ in the last bit).
        """
        flat = np.asarray(action, np.float64).reshape(-1)
        if self._all_bounded:
            scaled = (flat - self._center64) / self._half_range64
            return np.clip(scaled, -1.0, 1.0).astype(np.float32)
        scaled, b = flat.copy(), self._bounded
        scaled[b] = np.clip((flat[b] - self._center64[b]) / self._half_range64[b], -1.0, 1.0)
        return scaled.astype(np.float32)

    def to_env(self, normalized: np.ndarray) -> np.ndarray:
        """A normalized action as the env's action (its shape and dtype), computed in float64."""
        action = self._center64 + self._half_range64 * np.asarray(normalized, np.float64)
        return action.reshape(self.shape).astype(self.dtype)

    def _clip(self, scaled: np.ndarray) -> np.ndarray:
        if self._all_bounded:
            # np.clip's minimum(maximum(x, -1), 1), NaN kept, at a third of its cost (the
            # wrapper normalizes every step's action)
            np.maximum(scaled, self._minus_one, out=scaled)
            return np.minimum(scaled, self._one, out=scaled)
        return np.where(self._bounded, np.clip(scaled, -1.0, 1.0), scaled).astype(np.float32)
