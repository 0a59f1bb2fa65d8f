"""The schedule of faults that come and go: dropped and stuck actions, dropped observations."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from terl_wrappers.wrappers.perturbations._common import _count, _noise_generator, _probability


class _Faults(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Faults that start with a probability per step and last ``steps`` steps (RWRL's rule).

    Faults cover *leaves*: the action, or each floating-point Box of the observation (a
    subclass names their shapes in :meth:`_start_faults`, at the start of every episode). At
    every step one uniform number is drawn per entry of every leaf (``per_entry``), or one for
    all of them; where no fault goes on and it is below ``probability``, a fault starts and lasts
    ``steps`` steps, this one included. The numbers come from the wrapper's own generator,
    seeded by ``seed`` and reseeded by ``reset(seed=...)``; a fault going on ends at a reset.

    Subclasses record their constructor's arguments (``RecordConstructorArgs``) before calling
    this constructor, and implement :meth:`_start_episode`.
    """

    _SALT: ClassVar[int]

    def __init__(
        self,
        env: gym.Env[Any, Any],
        probability: float,
        *,
        steps: int,
        per_entry: bool,
        seed: int | None,
    ) -> None:
        gym.Wrapper.__init__(self, env)
        self._probability = _probability("probability", probability)
        self._steps = _count("steps", steps, 1)
        if not isinstance(per_entry, bool | np.bool_):
            raise TypeError(f"per_entry must be a bool, got {type(per_entry).__name__}")
        self._per_entry = bool(per_entry)
        self._rng = _noise_generator(seed, self._SALT)

    @property
    def probability(self) -> float:
        """The probability per step (and per entry with ``per_entry``) that a fault starts."""
        return self._probability

    @property
    def steps(self) -> int:
        """Steps a fault lasts."""
        return self._steps

    @property
    def per_entry(self) -> bool:
        """Whether each entry has its own faults (else the whole action or observation has)."""
        return self._per_entry

    def _start_episode(self) -> None:
        raise NotImplementedError

    def _start_faults(self, shapes: Sequence[tuple[int, ...]]) -> None:
        """No fault goes on, in leaves of these shapes."""
        self._fault_shapes = [tuple(shape) for shape in shapes]
        # Without per_entry one counter per leaf, all of them fed the same draw.
        self._left = [
            np.zeros(shape if self._per_entry else (), dtype=np.int64)
            for shape in self._fault_shapes
        ]

    def _draw_faults(self) -> list[np.ndarray]:
        """Draws this step's fault starts; per leaf, the entries under a fault now."""
        if self._per_entry:
            draws = [np.asarray(self._rng.random(shape)) for shape in self._fault_shapes]
        else:
            draws = [np.asarray(self._rng.random(()))] * len(self._fault_shapes)
        masks = []
        for i, shape in enumerate(self._fault_shapes):
            starts = (self._left[i] == 0) & (draws[i] < self._probability)
            self._left[i] = np.where(starts, self._steps, self._left[i])
            faulty = self._left[i] > 0
            self._left[i] = np.where(faulty, self._left[i] - 1, self._left[i])
            masks.append(np.broadcast_to(faulty, shape).copy())
        return masks

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the inner env (a given ``seed`` also reseeds the faults); no fault goes on."""
        if seed is not None:
            self._rng = _noise_generator(seed, self._SALT)
        self._start_episode()
        return self.env.reset(seed=seed, options=options)
