"""External pushes: random force impulses on the robot's root body."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import mujoco
import numpy as np

from terl_wrappers.wrappers.perturbations._common import (
    _RANDOM_PUSH_SALT,
    _count,
    _name_ids,
    _noise_generator,
    _non_negative,
    _physics_accessor,
    _probability,
)

_AXES = "xyz"


def _root_body(model: mujoco.MjModel) -> int:
    """The first body attached to the world that can move (the robot's torso or pelvis)."""
    for body in range(1, model.nbody):
        if model.body_parentid[body] == 0 and model.body_weldid[body] != 0:
            return body
    raise ValueError("the model has no movable body attached to the world; name one in body=")


def _movable_axes(model: mujoco.MjModel, body: int, axes: str) -> tuple[int, ...]:
    """The world axes among ``axes`` along which the body's centre of mass can move.

    Read from the translational Jacobian of its centre of mass at the model's reference pose: a
    planar walker (slide joints along x and z) cannot move along y.
    """
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    jacobian = np.zeros((3, model.nv))
    mujoco.mj_jacBodyCom(model, data, jacobian, None, body)
    return tuple(_AXES.index(a) for a in axes if np.any(jacobian[_AXES.index(a)] != 0))


class RandomPush(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Pushes the robot's root body with random force impulses (``MjData.xfrc_applied``).

    A push is a constant force on the body's centre of mass for ``duration`` control steps, in a
    random direction: uniform on the unit circle (or sphere, or the two directions of one axis)
    spanned by ``axes``. Its magnitude is ``force`` newtons, or ``relative_force`` times the
    weight of the body and of everything attached to it (``body_subtreemass`` times the gravity's
    norm, read from the model at the push, so that a :class:`MassScale` or
    :class:`GravityScale` below this wrapper changes it; for the root body that is the whole
    robot's weight). Pushes start, when no push is going on, with probability ``probability``
    at every step, or at every ``period``-th step of an episode (steps ``period``,
    ``2 * period``, ...). The force is added to ``xfrc_applied`` of the body for the inner env's
    step only, then the previous value is put back, so nothing of it is left in the physics
    between steps, after a reset or after :meth:`close`, and stacked pushes add up.

    Seeding: the directions (and, with ``probability``, the starts) come from the wrapper's own
    generator, seeded by ``seed`` and reseeded by ``reset(seed=...)``; a push going on ends at a
    reset.

    Supported environments: those of :class:`MassScale` (dm_control through Shimmy, Gymnasium
    MuJoCo, ``terl/H1Walk-v0``).

    Args:
        env: A MuJoCo environment.
        force: The push's magnitude in newtons, finite and >= 0.
        relative_force: The push's magnitude relative to the weight of the body's subtree,
            finite and >= 0 (give ``force`` or ``relative_force``, not both).
        probability: The probability that a push starts at a step, in [0, 1].
        period: Steps between push starts, an int >= ``duration`` (give ``probability`` or
            ``period``, not both).
        duration: Control steps a push lasts, an int >= 1.
        body: Name of the pushed body; ``None``: the first movable body attached to the world
            (the torso of both walkers, the pelvis of the H1).
        axes: World axes the push direction spans, some of ``"xyz"`` (``"x"``: forward or back,
            ``"xy"``: any horizontal direction, ``"xyz"``: any direction); ``None``: the
            horizontal axes along which the body can move (``"x"`` for the planar walkers,
            ``"xy"`` for the H1).
        seed: Seeds the pushes; ``reset(seed=...)`` reseeds them. ``None``: fresh entropy.

    Raises:
        TypeError: If the env has no MuJoCo physics or an argument has the wrong type.
        ValueError: If a value is out of range, both or neither of a pair of alternatives is
            given, ``body`` names an unknown body or the world body, ``axes`` is malformed, or
            the body cannot move along any of the axes.

    Attributes:
        last_force: The force (world frame, newtons) applied during the last step; zeros when
            there was no push.

    Example:
        >>> import gymnasium as gym
        >>> import numpy as np
        >>> from terl_wrappers import RandomPush
        >>> env = RandomPush(gym.make("Walker2d-v5"), relative_force=0.5, period=10, duration=2)
        >>> env.pushed_body, env.axes
        ('torso', 'x')
        >>> _ = env.reset(seed=0)
        >>> forces = []
        >>> for _ in range(12):
        ...     _ = env.step(np.zeros(6, dtype=np.float32))
        ...     forces.append(float(np.abs(env.last_force).sum()))
        >>> [round(f) for f in forces]  # half the walker's weight: 23.68 kg * 9.81 m/s^2 / 2
        [0, 0, 0, 0, 0, 0, 0, 0, 0, 116, 116, 0]
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        force: float | None = None,
        *,
        relative_force: float | None = None,
        probability: float | None = None,
        period: int | None = None,
        duration: int = 1,
        body: str | None = None,
        axes: str | None = None,
        seed: int | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self,
            force=force,
            relative_force=relative_force,
            probability=probability,
            period=period,
            duration=duration,
            body=body,
            axes=axes,
            seed=seed,
        )
        gym.Wrapper.__init__(self, env)
        if (force is None) == (relative_force is None):
            raise ValueError("give exactly one of force (newtons) and relative_force")
        self._force = None if force is None else _non_negative("force", force)
        self._relative_force = (
            None if relative_force is None else _non_negative("relative_force", relative_force)
        )
        if (probability is None) == (period is None):
            raise ValueError("give exactly one of probability (per step) and period (steps)")
        self._duration = _count("duration", duration, 1)
        self._probability = (
            None if probability is None else _probability("probability", probability)
        )
        self._period = None if period is None else _count("period", period, self._duration)
        self._physics = _physics_accessor(env, "RandomPush")
        model, _ = self._physics()
        if body is None:
            self._body = _root_body(model)
        else:
            if not isinstance(body, str):
                raise TypeError(f"body must be a body name, got {type(body).__name__}")
            self._body = int(_name_ids(model, mujoco.mjtObj.mjOBJ_BODY, "body", [body])[0])
            if self._body == 0:
                raise ValueError("the world body cannot be pushed")
        if axes is None:
            self._axes = _movable_axes(model, self._body, "xy")
            if not self._axes:
                raise ValueError(
                    f"body {model.body(self._body).name!r} cannot move horizontally; "
                    "give the push directions in axes="
                )
        else:
            if not isinstance(axes, str):
                raise TypeError(f"axes must be a string of x, y, z, got {type(axes).__name__}")
            if not axes or set(axes) - set(_AXES) or len(set(axes)) != len(axes):
                raise ValueError(f"axes must be distinct letters of 'xyz', got {axes!r}")
            self._axes = tuple(sorted(_AXES.index(a) for a in axes))
        self._rng = _noise_generator(seed, _RANDOM_PUSH_SALT)
        self._steps = 0
        self._left = 0  # steps the current push still lasts
        self._direction = np.zeros(3)
        self.last_force = np.zeros(3)

    # ----------------------------------------------------------------------------- properties
    @property
    def pushed_body(self) -> str:
        """Name of the pushed body."""
        model, _ = self._physics()
        return model.body(self._body).name

    @property
    def axes(self) -> str:
        """The world axes the push direction spans (``"x"``, ``"xy"``, ...)."""
        return "".join(_AXES[a] for a in self._axes)

    @property
    def duration(self) -> int:
        """Control steps a push lasts."""
        return self._duration

    def magnitude(self) -> float:
        """The push's magnitude in newtons (for ``relative_force``, in the model as it is now)."""
        if self._force is not None:
            return self._force
        model, _ = self._physics()
        weight = float(model.body_subtreemass[self._body]) * float(
            np.linalg.norm(model.opt.gravity)
        )
        return self._relative_force * weight

    # ---------------------------------------------------------------------------- gym methods
    def _draw_direction(self) -> np.ndarray:
        direction = np.zeros(3)
        if len(self._axes) == 1:
            direction[self._axes[0]] = 1.0 if self._rng.random() < 0.5 else -1.0
            return direction
        while True:  # uniform on the circle or sphere: a normalized Gaussian
            sample = self._rng.standard_normal(len(self._axes))
            norm = float(np.linalg.norm(sample))
            if norm > 1e-12:
                direction[list(self._axes)] = sample / norm
                return direction

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the inner env (a given ``seed`` also reseeds the pushes); no push goes on."""
        if seed is not None:
            self._rng = _noise_generator(seed, _RANDOM_PUSH_SALT)
        self._steps = 0
        self._left = 0
        self.last_force = np.zeros(3)
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the inner env, with the body pushed if a push goes on (or starts) now."""
        self._steps += 1
        if self._probability is not None:
            starts = self._rng.random() < self._probability
        else:
            starts = self._steps % self._period == 0
        if self._left == 0 and starts:
            self._left = self._duration
            self._direction = self._draw_direction()
        if self._left == 0:
            self.last_force = np.zeros(3)
            return self.env.step(action)
        self._left -= 1
        force = self.magnitude() * self._direction
        _, data = self._physics()
        saved = np.array(data.xfrc_applied[self._body], copy=True)
        data.xfrc_applied[self._body, :3] += force
        try:
            result = self.env.step(action)
        finally:
            _, data = self._physics()  # the same data unless the step rebuilt the physics
            data.xfrc_applied[self._body] = saved
        self.last_force = force
        return result
