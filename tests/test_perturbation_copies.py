"""Copies of the perturbation wrappers: ``copy.deepcopy``, pickle and ``AsyncVectorEnv``.

A copy must be perturbed the same way as the original (its own model holds the same values, its
episodes are the same) and must never touch the original (resetting or closing the copy leaves
the original's model as it was).
"""

from __future__ import annotations

import copy
import pickle
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from terl_wrappers import (
    ActionDelay,
    ActionNoise,
    ActuatorStrength,
    DroppedActions,
    DroppedObservations,
    FrictionScale,
    GravityScale,
    MassScale,
    ObservationNoise,
    RandomPush,
    StuckActions,
    make_env,
)
from terl_wrappers.envs.factory import register_dm_control

DMC = "dm_control/walker-walk-v0"
WALKER2D = "Walker2d-v5"

#: Every perturbation wrapper, with arguments that change something at once.
WRAPPERS: dict[str, Callable[[gym.Env[Any, Any]], gym.Env[Any, Any]]] = {
    "MassScale": lambda env: MassScale(env, 1.5),
    "FrictionScale": lambda env: FrictionScale(env, 0.3),
    "ActuatorStrength": lambda env: ActuatorStrength(env, 0.6),
    "GravityScale": lambda env: GravityScale(env, 1.3),
    "RandomPush": lambda env: RandomPush(env, relative_force=0.5, probability=0.3, duration=2),
    "ActionNoise": lambda env: ActionNoise(env, 0.2),
    "ActionDelay": lambda env: ActionDelay(env, 2),
    "DroppedActions": lambda env: DroppedActions(env, 0.3),
    "StuckActions": lambda env: StuckActions(env, 0.3),
    "ObservationNoise": lambda env: ObservationNoise(env, 0.05),
    "DroppedObservations": lambda env: DroppedObservations(env, 0.2, fill="last"),
}
PHYSICS = {"MassScale", "FrictionScale", "ActuatorStrength", "GravityScale"}


def _model(env: gym.Env[Any, Any]) -> mujoco.MjModel:
    base = env.unwrapped
    return base._env.physics.model.ptr if hasattr(base, "_env") else base.model


def _snapshot(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    arrays = {
        name: np.array(getattr(model, name), copy=True)
        for name in dir(model)
        if not name.startswith("_") and isinstance(getattr(model, name, None), np.ndarray)
    }
    arrays["opt.gravity"] = np.array(model.opt.gravity, copy=True)
    return arrays


def _assert_same(before: dict[str, np.ndarray], after: dict[str, np.ndarray]) -> None:
    assert before.keys() == after.keys()
    for name in before:
        assert np.array_equal(before[name], after[name], equal_nan=True), name


def _flat(obs: Any) -> np.ndarray:
    if isinstance(obs, dict):
        return np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in obs.values()])
    return np.asarray(obs, dtype=np.float64).ravel()


def _episode(env: gym.Env[Any, Any], seed: int = 0, steps: int = 12) -> np.ndarray:
    out = [_flat(env.reset(seed=seed)[0])]
    rng = np.random.default_rng(seed)
    space = env.action_space
    for _ in range(steps):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, space.shape).astype(space.dtype))
        out.append(np.append(_flat(obs), float(reward)))
    return np.concatenate(out)


def _base(env_id: str, picklable: bool) -> gym.Env[Any, Any]:
    if env_id == DMC and picklable:  # make_env's FlattenObservation holds a lambda
        register_dm_control()
        return gym.make(DMC, max_episode_steps=100)
    return make_env(env_id, max_episode_steps=100)


@pytest.mark.parametrize("env_id", [WALKER2D, DMC])
@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
@pytest.mark.parametrize("name", WRAPPERS)
def test_a_copy_is_perturbed_like_the_original_and_never_touches_it(name, how, env_id):
    build = WRAPPERS[name]
    picklable = how == "pickle"
    reference = _episode(build(_base(env_id, picklable)))
    nominal = _snapshot(_model(_base(env_id, picklable)))
    original = build(_base(env_id, picklable))
    _episode(original, seed=3)  # a used env: mid-episode state, generators drawn from
    perturbed = _snapshot(_model(original))
    if name in PHYSICS:
        assert not all(np.array_equal(perturbed[k], nominal[k]) for k in nominal)

    if how == "deepcopy":
        duplicate = copy.deepcopy(original)
    else:
        duplicate = pickle.loads(pickle.dumps(original))
    assert _model(duplicate) is not _model(original)
    _assert_same(perturbed, _snapshot(_model(duplicate)))  # perturbed already, before a reset
    assert np.array_equal(_episode(duplicate), reference)
    _assert_same(perturbed, _snapshot(_model(duplicate)))  # once, not compounded by the reset
    duplicate_model = _model(duplicate)
    duplicate.close()
    if env_id == WALKER2D:  # dm_control frees its model on close
        _assert_same(nominal, _snapshot(duplicate_model))  # the copy restored its own model

    _assert_same(perturbed, _snapshot(_model(original)))  # the original's model is untouched
    assert np.array_equal(_episode(original), reference)
    original.close()


def test_copies_of_a_stack_share_one_record_and_restore_exactly():
    env = make_env(WALKER2D)
    nominal = _snapshot(_model(env))
    stack = GravityScale(FrictionScale(MassScale(MassScale(env, 2.0), 0.5), 0.5), 2.0)
    duplicate = pickle.loads(pickle.dumps(stack))
    _assert_same(_snapshot(_model(stack)), _snapshot(_model(duplicate)))
    for seed in range(3):
        duplicate.reset(seed=seed)
    _assert_same(_snapshot(_model(stack)), _snapshot(_model(duplicate)))
    twice = copy.deepcopy(duplicate)  # a copy of a copy
    _assert_same(_snapshot(_model(stack)), _snapshot(_model(twice)))
    for wrapped in (twice, duplicate, stack):
        model = _model(wrapped)
        wrapped.close()
        _assert_same(nominal, _snapshot(model))


def _full_stack() -> gym.Env[Any, Any]:
    """Every perturbation wrapper on one Walker2d-v5."""
    env = MassScale(gym.make(WALKER2D, max_episode_steps=100), 1.5)
    env = GravityScale(ActuatorStrength(FrictionScale(env, 0.5), 0.7), 1.2)
    env = RandomPush(env, relative_force=0.3, probability=0.2)
    env = DroppedActions(ActionDelay(ActionNoise(env, 0.1), 2), 0.2)
    return DroppedObservations(ObservationNoise(StuckActions(env, 0.2), 0.01), 0.1)


def _rollout(envs: gym.vector.VectorEnv, steps: int = 10) -> np.ndarray:
    obs, _ = envs.reset(seed=0)
    out = [obs]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)
        out.append(envs.step(actions)[0])
    return np.stack(out)


def test_perturbed_envs_in_an_async_vector_env():
    """Sub-env 0 is built in its process; sub-env 1 is a perturbed env built here, pickled to
    its process (spawn pickles the env fns with what they hold) and copied there. Both run as
    the same envs do in this process, each perturbed, and the env built here is untouched
    (AsyncVectorEnv makes and closes a first env here, to read the spaces: a copy)."""
    sent = _full_stack()
    gravity = _model(sent).opt.gravity.copy()
    fns = [_full_stack, lambda env=sent: copy.deepcopy(env)]
    async_envs = gym.vector.AsyncVectorEnv(fns, context="spawn")
    try:
        in_subprocesses = _rollout(async_envs)
    finally:
        async_envs.close()
    here = gym.vector.SyncVectorEnv([_full_stack, _full_stack])
    in_process = _rollout(here)
    here.close()
    plain = gym.vector.SyncVectorEnv([lambda: gym.make(WALKER2D, max_episode_steps=100)] * 2)
    unperturbed = _rollout(plain)
    plain.close()
    assert np.array_equal(in_subprocesses, in_process)
    for i in range(2):  # each sub-env is perturbed
        assert not np.allclose(in_subprocesses[1:, i], unperturbed[1:, i])
    assert np.array_equal(gravity, [0.0, 0.0, -9.81 * 1.2])
    assert np.array_equal(_model(sent).opt.gravity, gravity)
