"""What the perturbation wrappers share: argument checks, seeded generators, the physics lookup."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

# Salts of the wrappers' generators: the same reset seed gives every wrapper of a stack its own,
# independent stream.
_ACTION_NOISE_SALT = 0xAC710
_OBSERVATION_NOISE_SALT = 0x0B5E4
_RANDOM_PUSH_SALT = 0x9B54
_DROPPED_ACTIONS_SALT = 0xD40AC
_STUCK_ACTIONS_SALT = 0x57ACC
_DROPPED_OBSERVATIONS_SALT = 0xD40B5


def _real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def _positive(name: str, value: Any) -> float:
    value = _real(name, value)
    if value <= 0:
        raise ValueError(f"{name} must be > 0, got {value}")
    return value


def _non_negative(name: str, value: Any) -> float:
    value = _real(name, value)
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")
    return value


def _probability(name: str, value: Any) -> float:
    value = _real(name, value)
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value}")
    return value


def _count(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def _names(name: str, value: Sequence[str] | None) -> tuple[str, ...] | None:
    if value is None:
        return None
    if isinstance(value, str):
        raise TypeError(f"{name} must be a sequence of names, not a string")
    names = tuple(value)
    if not all(isinstance(item, str) for item in names):
        raise TypeError(f"{name} must hold strings, got {names!r}")
    return names


def _validate_sigma(sigma: Any) -> float:
    return _non_negative("sigma", sigma)


def _noise_generator(seed: int | None, salt: int) -> np.random.Generator:
    if seed is None:
        return np.random.default_rng()
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative int or None, got {seed!r}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), salt]))


class _Physics:
    """A callable returning an env's current ``(MjModel, MjData)`` (see :func:`_physics_accessor`).

    It looks the physics up on every call, from the env it holds, because dm_control may replace
    its physics (and so the model) when an environment is reset or reloaded. Holding the env (not
    a closure over it) makes it picklable, and a copy of a wrapper (``copy.deepcopy``, pickle)
    then holds an accessor of the copied env, never of the original.
    """

    def __init__(self, env: gym.Env[Any, Any], dm_control: bool) -> None:
        self.env = env
        self.dm_control = dm_control

    def __call__(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        base = self.env.unwrapped
        if self.dm_control:  # dm_control through Shimmy
            physics = base._env.physics
            return physics.model.ptr, physics.data.ptr
        return base.model, base.data


def _physics_accessor(env: gym.Env[Any, Any], user: str = "MassScale") -> _Physics:
    """A callable returning the env's current ``(MjModel, MjData)``.

    Supported: dm_control tasks through Shimmy (``env.unwrapped._env.physics``), Gymnasium's
    MuJoCo envs and ``terl/H1Walk-v0`` (``env.unwrapped.model`` and ``.data``).

    Raises:
        TypeError: If the env has no MuJoCo physics (the message names ``user``).
    """
    base = env.unwrapped
    dm_env = getattr(base, "_env", None)
    if dm_env is not None and hasattr(dm_env, "physics"):
        return _Physics(env, dm_control=True)
    model, data = getattr(base, "model", None), getattr(base, "data", None)
    if isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData):
        return _Physics(env, dm_control=False)
    raise TypeError(
        f"{user} needs a MuJoCo environment (dm_control through Shimmy, Gymnasium MuJoCo, or "
        f"an env whose unwrapped env has mujoco .model and .data), got {base!r}"
    )


def _name_ids(
    model: mujoco.MjModel, kind: mujoco.mjtObj, label: str, names: Sequence[str]
) -> np.ndarray:
    """Ids of named objects of one kind; a ValueError lists the model's names for a typo."""
    ids = []
    for name in names:
        object_id = mujoco.mj_name2id(model, kind, name)
        if object_id < 0:
            count = {
                mujoco.mjtObj.mjOBJ_BODY: model.nbody,
                mujoco.mjtObj.mjOBJ_GEOM: model.ngeom,
                mujoco.mjtObj.mjOBJ_ACTUATOR: model.nu,
            }[kind]
            known = [mujoco.mj_id2name(model, kind, i) for i in range(count)]
            raise ValueError(f"no {label} named {name!r}; the model's {label}s are {known}")
        ids.append(object_id)
    return np.unique(np.asarray(ids, dtype=np.int64))
