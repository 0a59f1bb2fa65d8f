"""The paper's zero-shot perturbations: body mass, action noise and observation noise.

Each wrapper changes one thing and leaves everything else as it was, so that a trained policy can
be evaluated under a perturbation it never saw in training:

* :class:`MassScale` multiplies the masses (and inertias) of the robot's bodies by a factor;
* :class:`ActionNoise` adds Gaussian noise to every action, relative to the action range;
* :class:`ObservationNoise` adds Gaussian noise to every observation.

The noise wrappers draw from their own generator, seeded by ``seed`` at construction and reseeded
by ``reset(seed=...)``, so that an evaluation is reproducible and two wrappers of one stack never
draw the same numbers.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, SupportsFloat

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

# Salts of the noise generators: the same reset seed gives the two wrappers independent streams.
_ACTION_NOISE_SALT = 0xAC710
_OBSERVATION_NOISE_SALT = 0x0B5E4


def _real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def _validate_sigma(sigma: Any) -> float:
    sigma = _real("sigma", sigma)
    if sigma < 0:
        raise ValueError(f"sigma must be >= 0, got {sigma}")
    return sigma


def _noise_generator(seed: int | None, salt: int) -> np.random.Generator:
    if seed is None:
        return np.random.default_rng()
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), salt]))


# ------------------------------------------------------------------------------------ mass scale
def _physics_accessor(
    env: gym.Env[Any, Any],
) -> Callable[[], tuple[mujoco.MjModel, mujoco.MjData]]:
    """A function returning the env's current ``(MjModel, MjData)``.

    A function, not the pair, because dm_control may replace its physics (and so the model) when
    an environment is reset or reloaded.
    """
    base = env.unwrapped
    dm_env = getattr(base, "_env", None)
    if dm_env is not None and hasattr(dm_env, "physics"):  # dm_control through Shimmy

        def dm_control_physics() -> tuple[mujoco.MjModel, mujoco.MjData]:
            physics = dm_env.physics
            return physics.model.ptr, physics.data.ptr

        return dm_control_physics
    model, data = getattr(base, "model", None), getattr(base, "data", None)
    if isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData):
        # Gymnasium's MuJoCo envs and terl/H1Walk-v0 (env.unwrapped.model / .data).

        def mujoco_physics() -> tuple[mujoco.MjModel, mujoco.MjData]:
            return base.model, base.data

        return mujoco_physics
    raise TypeError(
        f"MassScale needs a MuJoCo environment (dm_control through Shimmy, Gymnasium MuJoCo, or "
        f"an env whose unwrapped env has mujoco .model and .data), got {base!r}"
    )


def _model_arrays(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Every array field of an ``MjModel`` (views into the model's memory)."""
    arrays = {}
    for name in dir(model):
        if name.startswith("_"):
            continue
        value = getattr(model, name, None)
        if isinstance(value, np.ndarray):
            arrays[name] = value
    return arrays


#: ``MjModel.stat`` fields that depend on geometry only: kept when the masses change (mj_setConst
#: would recompute them from ``qpos0``, overriding what the model's XML may have set for them).
_GEOMETRIC_STATISTICS = ("extent", "center", "meansize")
_MASS_STATISTICS = ("meaninertia", "meanmass")


def _read_statistics(model: mujoco.MjModel, names: Sequence[str]) -> dict[str, Any]:
    return {name: np.array(getattr(model.stat, name), copy=True) for name in names}


def _write_statistics(model: mujoco.MjModel, values: dict[str, Any]) -> None:
    for name, value in values.items():
        if np.ndim(value):
            getattr(model.stat, name)[:] = value
        else:
            setattr(model.stat, name, float(value))


@dataclass
class _UnscaledModel:
    """What one MuJoCo model held before any :class:`MassScale` changed it.

    Shared by every wrapper on the model (stacked or not), so that each one scales the model's
    original masses, never masses another wrapper already scaled. Invariant: a field that is not
    in ``originals`` still holds its original value.

    Attributes:
        statistics: ``model.stat``'s geometric and mass statistics before any scaling.
        originals: Original values of every field a scaling changed.
        written: ``(body_mass, body_inertia)`` as a wrapper last wrote them, ``None`` before;
            values that differ from them were set by the task (new originals).
        diffed: The factors (as bytes) whose changes to the model are all in ``originals``.
    """

    statistics: dict[str, Any]
    originals: dict[str, np.ndarray] = field(default_factory=dict)
    written: tuple[np.ndarray, np.ndarray] | None = None
    diffed: set[bytes] = field(default_factory=set)

    def original(self, model: mujoco.MjModel, name: str) -> np.ndarray:
        """The original value of a model field."""
        return self.originals[name] if name in self.originals else getattr(model, name)


#: Per model (by identity; a rebuilt model starts fresh), its values before any scaling.
_UNSCALED: weakref.WeakKeyDictionary[mujoco.MjModel, _UnscaledModel] = weakref.WeakKeyDictionary()


def _unscaled(model: mujoco.MjModel) -> _UnscaledModel:
    """The model's record; restarted when the task set the masses since a wrapper wrote them."""
    record = _UNSCALED.get(model)
    if record is not None and record.written is not None:
        mass, inertia = record.written
        if not (
            np.array_equal(model.body_mass, mass) and np.array_equal(model.body_inertia, inertia)
        ):
            # The task reset or randomized the masses: its values (and the derived constants
            # it left) are the new originals.
            record = None
    if record is None:
        statistics = _read_statistics(model, _GEOMETRIC_STATISTICS + _MASS_STATISTICS)
        record = _UNSCALED[model] = _UnscaledModel(statistics)
    return record


def _write_masses(model: mujoco.MjModel, data: mujoco.MjData, factors: np.ndarray) -> None:
    """Make the model its original one with body ``i``'s mass and inertia times ``factors[i]``.

    Starts from the original values every time, so the result depends on the factors only, not
    on what was written before; all factors 1 restores the model bit for bit.
    """
    record = _unscaled(model)
    for name, values in record.originals.items():
        getattr(model, name)[...] = values
    _write_statistics(model, record.statistics)
    ids = np.flatnonzero(factors != 1.0)
    if len(ids):
        # The first time with these factors, find every field they change (copying the whole
        # model, tens of MB with textures and meshes); later, the same fields change again.
        key = factors.tobytes()
        arrays = {} if key in record.diffed else _model_arrays(model)
        before = {name: a.copy() for name, a in arrays.items() if name not in record.originals}
        model.body_mass[ids] *= factors[ids]
        model.body_inertia[ids] *= factors[ids, None]
        # Recompute what MuJoCo derives from the masses; a scratch MjData keeps the env's state.
        mujoco.mj_setConst(model, mujoco.MjData(model))
        _write_statistics(model, {k: record.statistics[k] for k in _GEOMETRIC_STATISTICS})
        for name, values in before.items():
            if not np.array_equal(values, arrays[name], equal_nan=True):
                record.originals[name] = values
        record.diffed.add(key)
    record.written = (model.body_mass.copy(), model.body_inertia.copy())
    mujoco.mj_forward(model, data)


class MassScale(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Multiplies the mass and the inertia of the robot's bodies by ``scale``.

    The paper's dynamics perturbation (its text: "scaling the gravity of the robot body"; with
    gravity fixed, scaling a body's mass scales the gravitational force on it by the same factor).
    Mass and rotational inertia are scaled together, as if every body's density were multiplied
    by ``scale`` with its shape unchanged, so that each body's centre of mass and radius of
    gyration stay the same. MuJoCo's constants derived from the masses (subtree masses, inverse
    weights, ``actuator_acc0``, mean inertia and mass, ...) are then recomputed with
    :func:`mujoco.mj_setConst`, so that the model is what MuJoCo would compile from the scaled
    masses; the geometric statistics (``stat.extent``, ``stat.center``, ``stat.meansize``, which
    rendering reads) are kept.

    Scaled bodies: by default every body that can move, i.e. not welded to the world body
    (``body_weldid != 0``) and not a mocap body. The world body (id 0) and static geometry
    attached to it (floors, walls) are never touched. ``bodies`` picks bodies by name instead.

    Supported environments: dm_control tasks through Shimmy (``dm_control/*`` ids; the physics of
    ``env.unwrapped._env.physics``), Gymnasium's MuJoCo envs and ``terl/H1Walk-v0``
    (``env.unwrapped.model``).

    Scaling is always relative to the model's original masses, which are recorded once per model
    and shared by every wrapper on it. Stacked wrappers multiply: ``MassScale(MassScale(env, 2),
    2)`` makes the bodies 4 times as heavy as the original, however often it is reset. Wrappers
    that do not wrap each other (two ``MassScale(env, ...)`` of one env) do not: each one writes
    the original masses times its own scale when it is made and when it is reset. The masses are
    written at construction and checked after every ``reset``: if dm_control rebuilt its
    physics, or the task itself reset or randomized the masses, the model's current values become
    the new originals and are scaled again (then the first observation of that episode was
    computed before the re-scaling; dm_control's suite tasks keep their model across resets, so
    their observations are always consistent).

    :meth:`restore` (called by :meth:`close`) undoes this wrapper's scaling: the model gets the
    masses of the wrappers it wraps, or, without any, the original values of every model field
    the scaling changed, bit for bit.

    Args:
        env: A MuJoCo environment.
        scale: The factor, finite and > 0 (the paper: 0.5, 0.75, 1.25, 1.5).
        bodies: Names of the bodies to scale; ``None`` scales every body that can move.

    Raises:
        TypeError: If the env has no MuJoCo physics or ``scale`` is not a number.
        ValueError: If ``scale`` is not finite and > 0, or ``bodies`` names an unknown body or
            the world body.

    Example:
        >>> import gymnasium as gym
        >>> from terl_wrappers import MassScale
        >>> base = gym.make("HalfCheetah-v5")
        >>> masses = base.unwrapped.model.body_mass.copy()
        >>> env = MassScale(base, scale=1.5)
        >>> bool((env.unwrapped.model.body_mass[1:] == 1.5 * masses[1:]).all())
        True
        >>> float(env.unwrapped.model.body_mass[0])  # the world body
        0.0
        >>> stacked = MassScale(env, scale=2.0)
        >>> _ = stacked.reset(seed=0)
        >>> bool((stacked.unwrapped.model.body_mass[1:] == 3.0 * masses[1:]).all())
        True
        >>> stacked.close()  # restores both
        >>> bool((base.unwrapped.model.body_mass == masses).all())
        True
    """

    def __init__(
        self, env: gym.Env[Any, Any], scale: float, *, bodies: Sequence[str] | None = None
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, scale=scale, bodies=None if bodies is None else tuple(bodies)
        )
        gym.Wrapper.__init__(self, env)
        self._scale = _real("scale", scale)
        if self._scale <= 0:
            raise ValueError(f"scale must be > 0, got {self._scale}")
        if isinstance(bodies, str):
            raise TypeError("bodies must be a sequence of body names, not a string")
        self._body_names = None if bodies is None else tuple(bodies)
        self._physics = _physics_accessor(env)
        self._select_bodies(self._physics()[0])  # unknown names fail here, not at a reset
        self._applied = True
        self._write()

    # ----------------------------------------------------------------------------- properties
    @property
    def scale(self) -> float:
        """The mass factor."""
        return self._scale

    @property
    def scaled_bodies(self) -> tuple[str, ...]:
        """Names of the bodies whose mass and inertia are scaled."""
        model, _ = self._physics()
        return tuple(model.body(int(i)).name for i in self._select_bodies(model))

    @property
    def original_masses(self) -> np.ndarray:
        """A copy of the model's ``body_mass`` before any scaling (every body, world included)."""
        model, _ = self._physics()
        return np.array(_unscaled(model).original(model, "body_mass"), copy=True)

    @property
    def applied(self) -> bool:
        """Whether this wrapper's scale is in force (False after :meth:`restore`)."""
        return self._applied

    # ------------------------------------------------------------------------------- scaling
    def _select_bodies(self, model: mujoco.MjModel) -> np.ndarray:
        if self._body_names is None:
            ids = np.arange(1, model.nbody)
            movable = (model.body_weldid[ids] != 0) & (model.body_mocapid[ids] < 0)
            return ids[movable]
        ids = []
        for name in self._body_names:
            body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            if body_id < 0:
                names = [model.body(i).name for i in range(model.nbody)]
                raise ValueError(f"no body named {name!r}; the model's bodies are {names}")
            if body_id == 0:
                raise ValueError("the world body cannot be scaled")
            ids.append(body_id)
        return np.unique(np.asarray(ids, dtype=np.int64))

    def _factors(self, model: mujoco.MjModel) -> np.ndarray:
        """Per body, the product of the scales of this wrapper and of the applied ones it wraps."""
        factors = np.ones(model.nbody)
        env: gym.Env[Any, Any] = self
        while isinstance(env, gym.Wrapper):
            if isinstance(env, MassScale) and env._applied:
                factors[env._select_bodies(model)] *= env._scale
            env = env.env
        return factors

    def _write(self) -> None:
        """Make the model hold this stack's masses, unless it does already."""
        model, data = self._physics()
        record = _unscaled(model)
        factors = self._factors(model)
        mass = record.original(model, "body_mass") * factors
        inertia = record.original(model, "body_inertia") * factors[:, None]
        if not (
            np.array_equal(model.body_mass, mass) and np.array_equal(model.body_inertia, inertia)
        ):
            _write_masses(model, data, factors)

    def restore(self) -> None:
        """Undo this wrapper's scaling (the wrappers it wraps keep theirs), exactly.

        Idempotent. After it, the wrapper no longer re-applies the scale on reset; :meth:`reapply`
        scales the model again.
        """
        if self._applied:
            self._applied = False
            self._write()

    def reapply(self) -> None:
        """Scale the model again after :meth:`restore` (no-op while the scale is applied)."""
        if not self._applied:
            self._applied = True
            self._write()

    # ---------------------------------------------------------------------------- gym methods
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the inner env, then make sure its (possibly rebuilt) model is scaled."""
        obs, info = self.env.reset(seed=seed, options=options)
        if self._applied:
            self._write()
        return obs, info

    def close(self) -> None:
        """Restore the model, then close the inner env."""
        self.restore()
        super().close()


# ---------------------------------------------------------------------------------- action noise
class ActionNoise(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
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
        gym.Wrapper.__init__(self, env)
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
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the inner env with the noisy, clipped action."""
        clean = np.asarray(action, dtype=np.float64).reshape(self._low.shape)
        noise = self._rng.standard_normal(self._low.shape) * (self._sigma * self._half_range)
        noisy = np.clip(clean + noise, self._low, self._high)
        self.last_noise = noisy - clean
        return self.env.step(noisy.astype(self.env.action_space.dtype))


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


class ObservationNoise(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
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
        gym.Wrapper.__init__(self, env)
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
        obs, info = self.env.reset(seed=seed, options=options)
        return self.observation(obs), info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the inner env; noisy observation."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self.observation(obs), reward, terminated, truncated, info
