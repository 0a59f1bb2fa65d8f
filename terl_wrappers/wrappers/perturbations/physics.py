"""Physics perturbations: body masses, contact friction, actuator strength and gravity.

Each wrapper writes the model's nominal values times its factor, when it is made and after every
reset, so that the change is applied once however often the env is reset; stacked wrappers of
one kind multiply, and :meth:`restore` (called by ``close``) writes the nominal values back, bit
for bit. A copy of a wrapper (``copy.deepcopy``, pickle, a sub-env of an ``AsyncVectorEnv``)
perturbs its own copy of the model in the same way and never touches the original.
"""

from __future__ import annotations

import weakref
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from terl_wrappers.wrappers.perturbations._common import (
    _name_ids,
    _names,
    _non_negative,
    _physics_accessor,
    _positive,
)


class _ModelPerturbation(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """What the physics wrappers share: their controls, copying and pickling.

    A subclass writes its change into the model in :meth:`_write` (the model's nominal values
    times the factors of the applied wrappers of its kind in the stack, :meth:`_applied_stack`);
    the base writes it again after every reset and undoes it in :meth:`restore` (and
    :meth:`close`).

    Copying and pickling: each kind of wrapper records a model's nominal values in a registry,
    which maps a model (by identity) to what it held before any wrapper changed it. A copy of
    the wrapper has a copy of the model, unknown to the registry: the copy carries the
    original's record along (one record for a whole stack, through the copy's memo), registers
    it for its own model, and writes its perturbation again (a copied env rebuilt from its
    constructor arguments, as Gymnasium's MuJoCo envs and ``terl/H1Walk-v0`` are, starts from
    the nominal model; the record then sees values it did not write and starts afresh from
    them).
    """

    _REGISTRY: ClassVar[weakref.WeakKeyDictionary[mujoco.MjModel, Any]]

    def __init__(
        self, env: gym.Env[Any, Any], scale: float, *, zero_allowed: bool = False, **recorded: Any
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, scale=scale, **recorded)
        gym.Wrapper.__init__(self, env)
        self._physics = _physics_accessor(env, type(self).__name__)
        self._scale = (_non_negative if zero_allowed else _positive)("scale", scale)
        self._applied = True

    @property
    def scale(self) -> float:
        """The factor this wrapper multiplies its values by."""
        return self._scale

    def _write(self) -> None:
        raise NotImplementedError

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        model, _ = self._physics()
        state["_carried_record"] = self._REGISTRY.get(model)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        record = state.pop("_carried_record", None)
        self.__dict__.update(state)
        model, _ = self._physics()
        if record is not None and model not in self._REGISTRY:
            self._REGISTRY[model] = record
        if self._applied:
            self._write()

    def _applied_stack(self, kind: type[_ModelPerturbation]) -> Iterator[Any]:
        """This wrapper and those it wraps that are of ``kind`` and applied, outermost first."""
        env: gym.Env[Any, Any] = self
        while isinstance(env, gym.Wrapper):
            if isinstance(env, kind) and env._applied:
                yield env
            env = env.env

    @property
    def applied(self) -> bool:
        """Whether this wrapper's change is in force (False after :meth:`restore`)."""
        return self._applied

    def restore(self) -> None:
        """Undo this wrapper's change (the wrappers it wraps keep theirs), exactly.

        Idempotent. After it, the wrapper no longer re-applies its change on reset;
        :meth:`reapply` applies it again.
        """
        if self._applied:
            self._applied = False
            self._write()

    def reapply(self) -> None:
        """Apply the change again after :meth:`restore` (no-op while it is applied)."""
        if not self._applied:
            self._applied = True
            self._write()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the inner env, then make sure its (possibly rebuilt) model is changed."""
        obs, info = self.env.reset(seed=seed, options=options)
        if self._applied:
            self._write()
        return obs, info

    def close(self) -> None:
        """Restore the model's values, then close the inner env."""
        self.restore()
        super().close()


# ------------------------------------------------------------------------------------ mass scale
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


class MassScale(_ModelPerturbation):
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

    A copy (``copy.deepcopy``, pickle) scales its own copy of the model the same way and never
    touches the original's.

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

    _REGISTRY: ClassVar[weakref.WeakKeyDictionary[mujoco.MjModel, Any]] = _UNSCALED

    def __init__(
        self, env: gym.Env[Any, Any], scale: float, *, bodies: Sequence[str] | None = None
    ) -> None:
        if isinstance(bodies, str):
            raise TypeError("bodies must be a sequence of body names, not a string")
        names = None if bodies is None else tuple(bodies)
        super().__init__(env, scale, bodies=names)
        self._body_names = names
        self._select_bodies(self._physics()[0])  # unknown names fail here, not at a reset
        self._write()

    # ----------------------------------------------------------------------------- properties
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
        for wrapper in self._applied_stack(MassScale):
            factors[wrapper._select_bodies(model)] *= wrapper._scale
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


# ------------------------------------------------------------------------ scaled model fields
@dataclass
class _NominalField:
    """A model field's value before any wrapper scaled it, and as a wrapper last wrote it.

    Attributes:
        value: The nominal value.
        written: The value a wrapper last wrote, ``None`` before; a field that differs from it
            was set by the task (or the model was rebuilt): its current value is the new nominal.
    """

    value: np.ndarray
    written: np.ndarray | None = None


#: Per model (by identity), per field name, its nominal value (for the wrappers below).
_NOMINAL: weakref.WeakKeyDictionary[mujoco.MjModel, dict[str, _NominalField]] = (
    weakref.WeakKeyDictionary()
)


def _model_field(model: mujoco.MjModel, name: str) -> np.ndarray:
    """A view of a model field: ``"geom_friction"``, ``"opt.gravity"``."""
    value: Any = model
    for part in name.split("."):
        value = getattr(value, part)
    return value


def _field_record(model: mujoco.MjModel, name: str) -> _NominalField:
    """A field's record; restarted when the field holds a value no wrapper wrote."""
    records = _NOMINAL.setdefault(model, {})
    record = records.get(name)
    current = _model_field(model, name)
    if record is None or (
        record.written is not None and not np.array_equal(current, record.written)
    ):
        record = records[name] = _NominalField(np.array(current, copy=True))
    return record


class _FieldScale(_ModelPerturbation):
    """Multiplies model fields by per-entry factors, relative to their nominal values.

    Subclasses name the fields in ``_FIELDS`` and multiply their own factor into the entries
    they change in :meth:`_multiply`. Stacked wrappers of one class multiply; wrappers of one env
    that do not wrap each other each write the nominal values times their own factors (the rules
    of :class:`MassScale`).
    """

    _REGISTRY: ClassVar[weakref.WeakKeyDictionary[mujoco.MjModel, Any]] = _NOMINAL
    _FIELDS: ClassVar[tuple[str, ...]]

    def _multiply(self, model: mujoco.MjModel, factors: dict[str, np.ndarray]) -> None:
        raise NotImplementedError

    def _factors(self, model: mujoco.MjModel) -> dict[str, np.ndarray]:
        """Per field, the product of the factors of this wrapper and the applied ones it wraps."""
        factors = {name: np.ones(np.shape(_model_field(model, name))) for name in self._FIELDS}
        for wrapper in self._applied_stack(type(self)):
            wrapper._multiply(model, factors)
        return factors

    def _nominal(self, name: str) -> np.ndarray:
        """A copy of a field's nominal value."""
        model, _ = self._physics()
        return np.array(_field_record(model, name).value, copy=True)

    def _write(self) -> None:
        """Make the model hold the nominal values times this stack's factors."""
        model, data = self._physics()
        changed = False
        for name, factor in self._factors(model).items():
            record = _field_record(model, name)
            current = _model_field(model, name)
            target = record.value * factor
            if not np.array_equal(current, target):
                current[...] = target
                changed = True
            record.written = np.array(current, copy=True)
        if changed:
            mujoco.mj_forward(model, data)  # derived quantities of the current state


class FrictionScale(_FieldScale):
    """Multiplies the contact friction of the model's geoms by ``scale``.

    Every coefficient of ``geom_friction`` (sliding, torsional and rolling) of the chosen geoms is
    multiplied by ``scale``; by default every geom (floor included) and every explicit contact
    pair (``pair_friction``, which overrides the geoms' values for its contacts). MuJoCo gives a
    contact the larger friction of its two geoms (of equal ``geom_priority``), so scaling every
    geom scales every contact's friction by exactly ``scale``. With ``geoms`` naming some geoms,
    only their coefficients (and those of the explicit pairs that involve them) change, and a
    contact with an unscaled geom of larger friction keeps that friction: to make a walker slip,
    scale the floor too (or leave ``geoms`` out).

    The values are written at construction and checked after every reset, relative to the
    nominal ones; stacked wrappers multiply, and :meth:`restore` (called by :meth:`close`) writes
    the values back, bit for bit. A copy (``copy.deepcopy``, pickle) scales its own model.

    Supported environments: those of :class:`MassScale` (dm_control through Shimmy, Gymnasium
    MuJoCo, ``terl/H1Walk-v0``).

    Args:
        env: A MuJoCo environment.
        scale: The factor, finite and > 0 (< 1: slippery, > 1: grippy).
        geoms: Names of the geoms to scale; ``None`` scales every geom and contact pair.

    Raises:
        TypeError: If the env has no MuJoCo physics, ``scale`` is not a number or ``geoms`` is a
            string.
        ValueError: If ``scale`` is not finite and > 0, or ``geoms`` names an unknown geom.

    Example:
        >>> import gymnasium as gym
        >>> from terl_wrappers import FrictionScale
        >>> base = gym.make("Walker2d-v5")
        >>> friction = base.unwrapped.model.geom_friction.copy()
        >>> env = FrictionScale(base, scale=0.5)
        >>> bool((env.unwrapped.model.geom_friction == 0.5 * friction).all())
        True
        >>> _ = env.reset(seed=0)  # applied once, however often the env is reset
        >>> _ = env.reset(seed=1)
        >>> bool((env.unwrapped.model.geom_friction == 0.5 * friction).all())
        True
        >>> env.close()  # restores the nominal friction
        >>> bool((base.unwrapped.model.geom_friction == friction).all())
        True
    """

    _FIELDS: ClassVar[tuple[str, ...]] = ("geom_friction", "pair_friction")

    def __init__(
        self, env: gym.Env[Any, Any], scale: float, *, geoms: Sequence[str] | None = None
    ) -> None:
        names = _names("geoms", geoms)
        super().__init__(env, scale, geoms=names)
        self._geom_names = names
        self._select(self._physics()[0])  # unknown names fail here, not at a reset
        self._write()

    @property
    def scaled_geoms(self) -> tuple[str, ...]:
        """Names of the geoms whose friction is scaled (``""`` for an unnamed geom)."""
        model, _ = self._physics()
        geoms, _ = self._select(model)
        return tuple(model.geom(int(i)).name for i in geoms)

    @property
    def nominal_friction(self) -> np.ndarray:
        """A copy of the model's ``geom_friction`` before any scaling (every geom)."""
        return self._nominal("geom_friction")

    def _select(self, model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
        """Ids of the scaled geoms and of the scaled contact pairs."""
        if self._geom_names is None:
            return np.arange(model.ngeom), np.arange(model.npair)
        geoms = _name_ids(model, mujoco.mjtObj.mjOBJ_GEOM, "geom", self._geom_names)
        pairs = np.flatnonzero(np.isin(model.pair_geom1, geoms) | np.isin(model.pair_geom2, geoms))
        return geoms, pairs

    def _multiply(self, model: mujoco.MjModel, factors: dict[str, np.ndarray]) -> None:
        geoms, pairs = self._select(model)
        factors["geom_friction"][geoms] *= self._scale
        factors["pair_friction"][pairs] *= self._scale


_FORCE_GAINS = (int(mujoco.mjtGain.mjGAIN_FIXED), int(mujoco.mjtGain.mjGAIN_AFFINE))
_FORCE_BIASES = (int(mujoco.mjtBias.mjBIAS_NONE), int(mujoco.mjtBias.mjBIAS_AFFINE))


class ActuatorStrength(_FieldScale):
    """Multiplies the force of the model's actuators by ``scale`` (weaker or stronger motors).

    MuJoCo's actuator force is ``gain * act + bias`` (clamped to ``forcerange`` where the
    actuator is force-limited). The wrapper multiplies the gain and bias parameters
    (``actuator_gainprm[:, :3]`` and ``actuator_biasprm[:, :3]``) and the force range
    (``actuator_forcerange``) by ``scale``, so that the same control gives ``scale`` times the
    force, and a position actuator keeps its target but pushes towards it ``scale`` times as
    hard (its stiffness and damping scale together), up to ``scale`` times its force limit.

    The gear (``actuator_gear``) is left alone: scaling it would scale the force too, but also
    the actuator's length (moving a position actuator's target) and MuJoCo's ``actuator_acc0``.
    Joint-level limits (``jnt_actfrcrange``, ``actuatorfrcrange`` in MJCF) are not scaled. Only
    actuators whose force is affine in the control (gain type fixed or affine, bias type none or
    affine: motors, position, velocity and damper actuators, ...) can be scaled; muscles and
    user-defined gains are refused.

    The values are written at construction and checked after every reset, relative to the
    nominal ones; stacked wrappers multiply, and :meth:`restore` (called by :meth:`close`) writes
    the values back, bit for bit. A copy (``copy.deepcopy``, pickle) scales its own model.

    Supported environments: those of :class:`MassScale` (dm_control through Shimmy, Gymnasium
    MuJoCo, ``terl/H1Walk-v0``).

    Args:
        env: A MuJoCo environment.
        scale: The factor, finite and > 0 (< 1: weaker actuators).
        actuators: Names of the actuators to scale; ``None`` scales every actuator.

    Raises:
        TypeError: If the env has no MuJoCo physics, ``scale`` is not a number or ``actuators``
            is a string.
        ValueError: If ``scale`` is not finite and > 0, ``actuators`` names an unknown actuator,
            or a chosen actuator's force is not affine in its control (a muscle, a user gain).

    Example:
        >>> import gymnasium as gym
        >>> from terl_wrappers import ActuatorStrength
        >>> base = gym.make("Walker2d-v5")
        >>> gains = base.unwrapped.model.actuator_gainprm[:, 0].copy()
        >>> env = ActuatorStrength(base, scale=0.6)
        >>> bool((env.unwrapped.model.actuator_gainprm[:, 0] == 0.6 * gains).all())
        True
        >>> weaker = ActuatorStrength(env, scale=0.5)  # stacked: 0.6 * 0.5
        >>> weaker.unwrapped.model.actuator_gainprm[:, 0].tolist()
        [0.3, 0.3, 0.3, 0.3, 0.3, 0.3]
        >>> weaker.close()  # restores both
        >>> bool((base.unwrapped.model.actuator_gainprm[:, 0] == gains).all())
        True
    """

    _FIELDS: ClassVar[tuple[str, ...]] = (
        "actuator_gainprm",
        "actuator_biasprm",
        "actuator_forcerange",
    )

    def __init__(
        self, env: gym.Env[Any, Any], scale: float, *, actuators: Sequence[str] | None = None
    ) -> None:
        names = _names("actuators", actuators)
        super().__init__(env, scale, actuators=names)
        self._actuator_names = names
        self._select(self._physics()[0])  # unknown names and muscles fail here
        self._write()

    @property
    def scaled_actuators(self) -> tuple[str, ...]:
        """Names of the actuators whose force is scaled."""
        model, _ = self._physics()
        return tuple(model.actuator(int(i)).name for i in self._select(model))

    @property
    def nominal_gains(self) -> np.ndarray:
        """A copy of the model's ``actuator_gainprm`` before any scaling (every actuator)."""
        return self._nominal("actuator_gainprm")

    def _select(self, model: mujoco.MjModel) -> np.ndarray:
        if self._actuator_names is None:
            ids = np.arange(model.nu)
        else:
            ids = _name_ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "actuator", self._actuator_names)
        for i in ids:
            if (
                int(model.actuator_gaintype[i]) not in _FORCE_GAINS
                or int(model.actuator_biastype[i]) not in _FORCE_BIASES
            ):
                raise ValueError(
                    f"actuator {model.actuator(int(i)).name!r} has a force that is not affine in "
                    "its control (a muscle or a user gain): ActuatorStrength cannot scale it; "
                    "name the other actuators in actuators="
                )
        return ids

    def _multiply(self, model: mujoco.MjModel, factors: dict[str, np.ndarray]) -> None:
        ids = self._select(model)
        factors["actuator_gainprm"][ids, :3] *= self._scale
        factors["actuator_biasprm"][ids, :3] *= self._scale
        factors["actuator_forcerange"][ids] *= self._scale


class GravityScale(_FieldScale):
    """Multiplies the model's gravity (``opt.gravity``) by ``scale``.

    Every body's weight changes by ``scale`` while its mass (and so its inertia against the
    actuators and contacts) stays: unlike :class:`MassScale`, the robot does not get harder to
    accelerate, only heavier to hold up. ``scale = 0`` switches gravity off.

    The value is written at construction and checked after every reset, relative to the
    nominal one; stacked wrappers multiply, and :meth:`restore` (called by :meth:`close`) writes
    the value back, bit for bit. A copy (``copy.deepcopy``, pickle) scales its own model.

    Supported environments: those of :class:`MassScale` (dm_control through Shimmy, Gymnasium
    MuJoCo, ``terl/H1Walk-v0``).

    Args:
        env: A MuJoCo environment.
        scale: The factor, finite and >= 0.

    Raises:
        TypeError: If the env has no MuJoCo physics or ``scale`` is not a number.
        ValueError: If ``scale`` is not finite and >= 0.

    Example:
        >>> import gymnasium as gym
        >>> from terl_wrappers import GravityScale
        >>> env = GravityScale(gym.make("Walker2d-v5"), scale=1.25)
        >>> env.unwrapped.model.opt.gravity.tolist()
        [0.0, 0.0, -12.2625]
        >>> env.close()
        >>> env.unwrapped.model.opt.gravity.tolist()
        [0.0, 0.0, -9.81]
    """

    _FIELDS: ClassVar[tuple[str, ...]] = ("opt.gravity",)

    def __init__(self, env: gym.Env[Any, Any], scale: float) -> None:
        super().__init__(env, scale, zero_allowed=True)
        self._write()

    @property
    def nominal_gravity(self) -> np.ndarray:
        """A copy of the model's ``opt.gravity`` before any scaling."""
        return self._nominal("opt.gravity")

    def _multiply(self, model: mujoco.MjModel, factors: dict[str, np.ndarray]) -> None:
        factors["opt.gravity"] *= self._scale
