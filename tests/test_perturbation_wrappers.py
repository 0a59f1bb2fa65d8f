"""Tests of the physics, push, action-fault and observation-fault wrappers on real MuJoCo physics.

Each wrapper is run on dm_control's walker-walk (through Shimmy) and Gymnasium's Walker2d-v5;
the physics ones, the pushes and the action delay also on terl/H1Walk-v0 (skipped without the
Menagerie H1). The checks read the physics back: the model's fields, ``data.ctrl``,
``xfrc_applied``, the contacts' friction, actuator forces and the bodies' velocities.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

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

DMC = "dm_control/walker-walk-v0"
WALKER2D = "Walker2d-v5"
H1 = "terl/H1Walk-v0"
WALKERS = [DMC, WALKER2D]
# The H1 runs only where Menagerie's H1 is (the root conftest skips it elsewhere, saying why).
WITH_H1 = [DMC, WALKER2D, pytest.param(H1, marks=pytest.mark.requires("h1"))]


def _make(env_id: str) -> gym.Env[Any, Any]:
    return make_env(env_id, max_episode_steps=200)


def _physics(env: gym.Env[Any, Any]) -> tuple[mujoco.MjModel, mujoco.MjData]:
    base = env.unwrapped
    if hasattr(base, "_env"):
        physics = base._env.physics
        return physics.model.ptr, physics.data.ptr
    return base.model, base.data


def _ctrl(env: gym.Env[Any, Any], action: np.ndarray) -> np.ndarray:
    """The ``data.ctrl`` an action gives (H1 maps [-1, 1] to position targets)."""
    base = env.unwrapped
    if hasattr(base, "action_to_ctrl"):
        return base.action_to_ctrl(np.asarray(action, dtype=np.float64))
    return np.asarray(action, dtype=np.float64)


def _actions(env: gym.Env[Any, Any], steps: int, seed: int = 0) -> list[np.ndarray]:
    space = env.action_space
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, space.shape).astype(space.dtype) for _ in range(steps)]


def _reset(env: gym.Env[Any, Any], seed: int | None) -> Any:
    """``env.reset(seed=seed)``; with ``None``, the task is seeded first (only the wrappers'
    constructor seeds are left to tell episodes apart)."""
    if seed is None:
        env.unwrapped.reset(seed=11)
    return env.reset(seed=seed)[0]


def _episode(env: gym.Env[Any, Any], seed: int | None, steps: int = 15) -> np.ndarray:
    """Reset observation, then per step the observation and the reward, for fixed actions."""
    obs = _reset(env, seed)
    out = [np.asarray(obs, dtype=np.float64).ravel()]
    for action in _actions(env, steps):
        obs, reward, *_ = env.step(action)
        out.append(np.append(np.asarray(obs, dtype=np.float64).ravel(), float(reward)))
    return np.concatenate(out)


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


# ------------------------------------------------------------------------------- FrictionScale
@pytest.mark.parametrize("env_id", WITH_H1)
def test_friction_scale_scales_the_contacts_friction_and_restores_it(env_id):
    env = _make(env_id)
    model, data = _physics(env)
    before = _snapshot(model)
    wrapped = FrictionScale(env, 0.4)
    assert np.array_equal(model.geom_friction, 0.4 * before["geom_friction"])
    assert np.array_equal(wrapped.nominal_friction, before["geom_friction"])
    assert len(wrapped.scaled_geoms) == model.ngeom
    for seed in range(3):  # applied once, never compounded
        wrapped.reset(seed=seed)
        assert np.array_equal(model.geom_friction, 0.4 * before["geom_friction"])
    # The contacts MuJoCo makes have the scaled friction: the larger one of their two geoms.
    contacts = 0
    for action in _actions(wrapped, 60):
        wrapped.step(action)
        for contact in data.contact[: data.ncon]:
            pair = before["geom_friction"][[contact.geom1, contact.geom2], 0]
            assert contact.friction[0] == pytest.approx(0.4 * pair.max(), rel=1e-12)
            contacts += 1
    assert contacts > 0, "the robot never touched the floor"
    wrapped.close()
    _assert_same(before, _snapshot(model))


def test_friction_scale_named_geoms_and_stacking():
    env = _make(DMC)
    model, _ = _physics(env)
    nominal = model.geom_friction.copy()
    feet = FrictionScale(env, 0.5, geoms=["left_foot", "right_foot"])
    assert feet.scaled_geoms == ("right_foot", "left_foot")  # model order
    ids = [model.geom("left_foot").id, model.geom("right_foot").id]
    others = np.setdiff1d(np.arange(model.ngeom), ids)
    assert np.array_equal(model.geom_friction[ids], 0.5 * nominal[ids])
    assert np.array_equal(model.geom_friction[others], nominal[others])
    stacked = FrictionScale(feet, 3.0)  # every geom 3x, the feet 1.5x
    stacked.reset(seed=0)
    assert np.array_equal(model.geom_friction[ids], 1.5 * nominal[ids])
    assert np.array_equal(model.geom_friction[others], 3.0 * nominal[others])
    stacked.restore()  # the inner one keeps its scale
    assert np.array_equal(model.geom_friction[ids], 0.5 * nominal[ids])
    with pytest.raises(ValueError, match="no geom named 'tail'"):
        FrictionScale(env, 0.5, geoms=["tail"])
    with pytest.raises(TypeError, match="geoms"):
        FrictionScale(env, 0.5, geoms="floor")
    stacked.reapply()
    stacked.close()
    assert np.array_equal(model.geom_friction, nominal)


# ----------------------------------------------------------------------------- ActuatorStrength
@pytest.mark.parametrize("env_id", WITH_H1)
def test_actuator_strength_scales_the_force_for_the_same_control(env_id):
    plain = _make(env_id)
    env = _make(env_id)
    model, data = _physics(env)
    before = _snapshot(model)
    wrapped = ActuatorStrength(env, 0.5)
    assert np.array_equal(model.actuator_gainprm[:, :3], 0.5 * before["actuator_gainprm"][:, :3])
    assert np.array_equal(model.actuator_gainprm[:, 3:], before["actuator_gainprm"][:, 3:])
    assert np.array_equal(model.actuator_biasprm[:, :3], 0.5 * before["actuator_biasprm"][:, :3])
    assert np.array_equal(model.actuator_forcerange, 0.5 * before["actuator_forcerange"])
    assert np.array_equal(model.actuator_gear, before["actuator_gear"])
    assert np.array_equal(wrapped.nominal_gains, before["actuator_gainprm"])
    assert len(wrapped.scaled_actuators) == model.nu
    if env_id == H1:  # position actuators: the stiffness scales with the gain (same target)
        assert np.array_equal(model.actuator_biasprm[:, 1], -model.actuator_gainprm[:, 0])

    # The same state and control: half the actuator force, another acceleration.
    plain_model, plain_data = _physics(plain)
    plain.reset(seed=3)
    wrapped.reset(seed=3)
    assert np.array_equal(plain_data.qpos, data.qpos)
    ctrl = _ctrl(env, _actions(env, 1)[0])
    for m, d in ((plain_model, plain_data), (model, data)):
        d.ctrl[:] = ctrl
        mujoco.mj_forward(m, d)
    assert np.abs(plain_data.actuator_force).max() > 0
    assert np.allclose(data.actuator_force, 0.5 * plain_data.actuator_force, rtol=1e-12, atol=0)
    assert not np.allclose(data.qacc, plain_data.qacc)
    assert not np.array_equal(_episode(wrapped, 0), _episode(plain, 0))
    wrapped.close()
    _assert_same(before, _snapshot(model))


def test_actuator_strength_named_actuators_and_refused_muscles():
    env = _make(DMC)
    model, _ = _physics(env)
    gains = model.actuator_gainprm[:, 0].copy()
    wrapped = ActuatorStrength(env, 2.0, actuators=["left_knee"])
    knee = model.actuator("left_knee").id
    assert wrapped.scaled_actuators == ("left_knee",)
    assert model.actuator_gainprm[knee, 0] == 2.0 * gains[knee]
    assert np.array_equal(np.delete(model.actuator_gainprm[:, 0], knee), np.delete(gains, knee))
    wrapped.restore()
    assert np.array_equal(model.actuator_gainprm[:, 0], gains)
    with pytest.raises(ValueError, match="no actuator named 'tail'"):
        ActuatorStrength(env, 2.0, actuators=["tail"])

    user_gain = mujoco.MjSpec.from_string(
        """<mujoco><worldbody><body><joint name="j" type="slide"/><geom size="0.1"/>
        </body></worldbody><actuator><general name="u" joint="j" gaintype="user"/></actuator>
        </mujoco>"""
    )

    class UserGainEnv(gym.Env[np.ndarray, np.ndarray]):
        def __init__(self) -> None:
            self.model = user_gain.compile()
            self.data = mujoco.MjData(self.model)
            self.action_space = gym.spaces.Box(0, 1, (1,), np.float64)
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float64)

    with pytest.raises(ValueError, match="not affine"):
        ActuatorStrength(UserGainEnv(), 0.5)


# --------------------------------------------------------------------------------- GravityScale
@pytest.mark.parametrize("env_id", WITH_H1)
def test_gravity_scale_changes_the_gravity_and_the_motion(env_id):
    plain = _make(env_id)
    env = _make(env_id)
    model, data = _physics(env)
    before = _snapshot(model)
    wrapped = GravityScale(env, 1.5)
    assert np.array_equal(model.opt.gravity, 1.5 * before["opt.gravity"])
    assert np.array_equal(wrapped.nominal_gravity, before["opt.gravity"])
    for seed in range(3):
        wrapped.reset(seed=seed)
        assert np.array_equal(model.opt.gravity, 1.5 * before["opt.gravity"])
    plain_model, plain_data = _physics(plain)
    plain.reset(seed=1)
    wrapped.reset(seed=1)
    mujoco.mj_forward(plain_model, plain_data)
    mujoco.mj_forward(model, data)
    assert not np.allclose(data.qacc, plain_data.qacc)
    assert not np.array_equal(_episode(wrapped, 0), _episode(plain, 0))
    wrapped.close()
    _assert_same(before, _snapshot(model))


def test_gravity_scale_stacks_and_survives_a_rebuilt_dmc_physics():
    from dm_control.suite import walker

    env = _make(DMC)
    physics = env.unwrapped._env.physics
    nominal = physics.model.opt.gravity.copy()
    first = GravityScale(env, 2.0)
    second = GravityScale(env, 0.5)  # another wrapper of the same env: 0.5x, not 1x
    assert np.array_equal(physics.model.opt.gravity, 0.5 * nominal)
    stacked = GravityScale(first, 0.75)
    stacked.reset(seed=0)
    assert np.array_equal(physics.model.opt.gravity, 1.5 * nominal)
    physics.model.opt.gravity[:] = [0.0, 0.0, -1.0]  # a task that sets its own gravity
    stacked.reset(seed=1)
    assert np.array_equal(physics.model.opt.gravity, [0.0, 0.0, -1.5])
    physics.model.opt.gravity[:] = nominal
    xml, assets = walker.get_model_and_assets()
    physics.reload_from_xml_string(xml, assets)  # a rebuilt physics: a fresh, nominal model
    stacked.reset(seed=2)
    assert np.array_equal(physics.model.opt.gravity, 1.5 * nominal)
    stacked.restore()
    first.restore()  # the rebuilt model was never the second wrapper's
    assert np.array_equal(physics.model.opt.gravity, nominal)
    second.restore()
    assert np.array_equal(physics.model.opt.gravity, nominal)
    assert np.array_equal(GravityScale(_make(WALKER2D), 0.0).unwrapped.model.opt.gravity, [0, 0, 0])


# ----------------------------------------------------------------------------------- RandomPush
def _com_velocity(model: mujoco.MjModel, data: mujoco.MjData, body: int) -> np.ndarray:
    velocity = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, velocity, 0)
    return velocity[3:]  # linear, world frame


@pytest.mark.parametrize("env_id", WITH_H1)
def test_random_push_changes_the_torso_velocity_along_the_push(env_id):
    plain = _make(env_id)
    pushed = RandomPush(_make(env_id), relative_force=1.0, period=4, duration=2, seed=0)
    model, data = _physics(pushed)
    plain_model, plain_data = _physics(plain)
    body = model.body(pushed.pushed_body).id
    assert pushed.pushed_body == ("pelvis" if env_id == H1 else "torso")
    assert pushed.axes == ("xy" if env_id == H1 else "x")
    weight = model.body_subtreemass[body] * np.linalg.norm(model.opt.gravity)
    assert pushed.magnitude() == pytest.approx(weight)
    plain.reset(seed=5)
    pushed.reset(seed=5)
    for t, action in enumerate(_actions(pushed, 8), start=1):
        plain.step(action)
        pushed.step(action)
        if t < 4:  # no push yet: the same episode
            assert not pushed.last_force.any()
            assert np.array_equal(data.qvel, plain_data.qvel)
        if t in (4, 5):
            force = pushed.last_force
            assert np.linalg.norm(force) == pytest.approx(weight)
            assert force[2] == 0 and (env_id == H1 or force[1] == 0)
            change = _com_velocity(model, data, body) - _com_velocity(plain_model, plain_data, body)
            assert np.dot(change, force) > 0.01 * np.linalg.norm(force)
        if t == 6:
            assert not pushed.last_force.any()
        assert not data.xfrc_applied.any()  # nothing is left in the physics between steps
    pushed.close()


def test_random_push_is_seeded_and_draws_its_own_stream():
    def run(seed: int | None, wrapper_seed: int | None = None) -> np.ndarray:
        env = RandomPush(_make(DMC), 40.0, probability=0.3, duration=2, seed=wrapper_seed)
        forces = []
        _reset(env, seed)
        for action in _actions(env, 20):
            env.step(action)
            forces.append(env.last_force.copy())
        return np.concatenate([np.stack(forces).ravel(), _episode(env, seed)])

    first = run(3)
    assert np.array_equal(first, run(3))
    assert not np.array_equal(first, run(4))
    assert np.array_equal(run(None, 7), run(None, 7))
    assert not np.array_equal(run(None, 7), run(None, 8))
    pushes = first[:60].reshape(20, 3)
    on = np.abs(pushes).sum(axis=1) > 0
    assert 0 < on.sum() < 20 and set(np.abs(pushes[on, 0])) == {40.0}

    # Three axes: any direction; a named body.
    env = RandomPush(_make(WALKER2D), 10.0, period=1, body="thigh", axes="xyz", seed=0)
    env.reset()
    env.step(_actions(env, 1)[0])
    assert env.pushed_body == "thigh" and env.axes == "xyz"
    assert np.linalg.norm(env.last_force) == pytest.approx(10.0)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"period": 1}, ValueError, "exactly one of force"),
        ({"force": 1.0, "relative_force": 1.0, "period": 1}, ValueError, "exactly one of force"),
        ({"force": 1.0}, ValueError, "exactly one of probability"),
        ({"force": 1.0, "probability": 0.1, "period": 2}, ValueError, "exactly one of prob"),
        ({"force": -1.0, "period": 1}, ValueError, "force"),
        ({"force": "1", "period": 1}, TypeError, "force"),
        ({"relative_force": math.nan, "period": 1}, ValueError, "relative_force"),
        ({"force": 1.0, "probability": 1.5}, ValueError, "probability"),
        ({"force": 1.0, "period": 0}, ValueError, "period"),
        ({"force": 1.0, "period": 2, "duration": 3}, ValueError, "period"),
        ({"force": 1.0, "period": 2.0}, TypeError, "period"),
        ({"force": 1.0, "period": 2, "duration": 0}, ValueError, "duration"),
        ({"force": 1.0, "period": 1, "body": "tail"}, ValueError, "no body named 'tail'"),
        ({"force": 1.0, "period": 1, "body": "world"}, ValueError, "world body"),
        ({"force": 1.0, "period": 1, "body": 1}, TypeError, "body"),
        ({"force": 1.0, "period": 1, "axes": "xw"}, ValueError, "axes"),
        ({"force": 1.0, "period": 1, "axes": "xx"}, ValueError, "axes"),
        ({"force": 1.0, "period": 1, "axes": ["x"]}, TypeError, "axes"),
        ({"force": 1.0, "period": 1, "seed": -1}, ValueError, "seed"),
    ],
)
def test_random_push_rejects_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        RandomPush(gym.make(WALKER2D), **kwargs)


# --------------------------------------------------------------------------------- action faults
@pytest.mark.parametrize("env_id", WITH_H1)
def test_action_delay_shifts_the_performed_actions_by_k_steps(env_id):
    env = ActionDelay(_make(env_id), 3)
    _, data = _physics(env)
    zero = _ctrl(env, np.zeros(env.action_space.shape))
    for seed in (0, 1):  # pending actions are discarded at a reset
        env.reset(seed=seed)
        actions = _actions(env, 10, seed=seed)
        for t, action in enumerate(actions):
            env.step(action)
            expected = zero if t < 3 else _ctrl(env, actions[t - 3])
            assert np.allclose(data.ctrl, expected, rtol=0, atol=1e-12), t
            assert np.array_equal(env.last_action, actions[t - 3] if t >= 3 else env.initial_action)

    initial = np.full(env.action_space.shape, 0.25, dtype=env.action_space.dtype)
    held = ActionDelay(_make(env_id), 2, initial_action=initial)
    held.reset(seed=0)
    held.step(_actions(held, 1)[0])
    assert np.allclose(_physics(held)[1].ctrl, _ctrl(held, initial), atol=1e-12)
    # No delay: the actions pass unchanged, the same episode as without the wrapper.
    assert np.array_equal(_episode(ActionDelay(_make(env_id), 0), 0), _episode(_make(env_id), 0))


def _fault_runs(mask: np.ndarray) -> list[int]:
    """Lengths of the runs of True in a 1-d bool sequence that end before its end."""
    runs, length = [], 0
    for value in mask:
        if value:
            length += 1
        elif length:
            runs.append(length)
            length = 0
    return runs


@pytest.mark.parametrize("env_id", WALKERS)
@pytest.mark.parametrize("per_entry", [False, True])
def test_dropped_actions_zero_the_performed_action(env_id, per_entry):
    env = DroppedActions(_make(env_id), 0.3, steps=2, per_entry=per_entry)
    _, data = _physics(env)
    env.reset(seed=0)
    masks = []
    for action in _actions(env, 80):
        env.step(action)
        mask = env.last_mask
        assert np.array_equal(data.ctrl[mask], np.zeros(mask.sum()))
        assert np.array_equal(data.ctrl[~mask], _ctrl(env, action)[~mask])
        masks.append(mask.copy())
    masks = np.stack(masks)
    assert 0 < masks.mean() < 0.9
    if not per_entry:
        assert (masks.all(axis=1) | ~masks.any(axis=1)).all()  # the whole action or none
    for column in masks.T:  # a drop lasts 2 steps; one may follow another at once
        assert all(run % 2 == 0 for run in _fault_runs(column))


@pytest.mark.parametrize("env_id", WALKERS)
@pytest.mark.parametrize("per_entry", [False, True])
def test_stuck_actions_repeat_the_previous_performed_action(env_id, per_entry):
    env = StuckActions(_make(env_id), 0.25, steps=3, per_entry=per_entry)
    _, data = _physics(env)
    env.reset(seed=1)
    previous = None
    masks = []
    for action in _actions(env, 80):
        env.step(action)
        mask = env.last_mask
        expected = _ctrl(env, action)
        if previous is not None:
            expected[mask] = previous[mask]
        assert np.array_equal(data.ctrl, expected)
        previous = data.ctrl.copy()
        masks.append(mask.copy())
    masks = np.stack(masks)
    assert 0 < masks.mean() < 0.9
    if not per_entry:
        assert (masks.all(axis=1) | ~masks.any(axis=1)).all()
    for column in masks.T:
        assert all(run % 3 == 0 for run in _fault_runs(column))


@pytest.mark.requires("h1")
def test_stuck_actions_on_the_h1():
    env = StuckActions(_make(H1), 0.5, seed=0)
    _, data = _physics(env)
    env.reset(seed=0)
    previous = None
    stuck = 0
    for action in _actions(env, 10):
        env.step(action)
        if env.last_mask.any() and previous is not None:
            assert np.array_equal(data.ctrl, previous)
            stuck += 1
        else:
            assert np.allclose(data.ctrl, _ctrl(env, action), atol=1e-12)
        previous = data.ctrl.copy()
    assert stuck > 0


@pytest.mark.parametrize("wrapper", [DroppedActions, StuckActions])
@pytest.mark.parametrize("env_id", WALKERS)
def test_action_faults_are_seeded(wrapper, env_id):
    def ctrl_trace(env: gym.Env[Any, Any], seed: int | None) -> np.ndarray:
        episode = _episode(env, seed, steps=25)
        return np.concatenate([episode, env.last_mask.ravel()])

    first = ctrl_trace(wrapper(_make(env_id), 0.2), 3)
    assert np.array_equal(first, ctrl_trace(wrapper(_make(env_id), 0.2), 3))
    assert not np.array_equal(first, ctrl_trace(wrapper(_make(env_id), 0.2), 4))
    by_constructor = ctrl_trace(wrapper(_make(env_id), 0.2, seed=5), None)
    assert np.array_equal(by_constructor, ctrl_trace(wrapper(_make(env_id), 0.2, seed=5), None))


def test_the_random_wrappers_of_one_stack_draw_independent_streams():
    env = StuckActions(DroppedActions(_make(WALKER2D), 0.5, per_entry=True), 0.5, per_entry=True)
    env.reset(seed=0)
    dropped, stuck = [], []
    for action in _actions(env, 20):
        env.step(action)
        dropped.append(env.env.last_mask.copy())
        stuck.append(env.last_mask.copy())
    assert not np.array_equal(np.stack(dropped), np.stack(stuck))


# --------------------------------------------------------------------------- observation faults
@pytest.mark.parametrize("env_id", WALKERS)
@pytest.mark.parametrize("per_entry", [True, False])
def test_dropped_observations_are_zeroed(env_id, per_entry):
    plain = _make(env_id)
    env = DroppedObservations(_make(env_id), 0.2, steps=2, per_entry=per_entry)
    clean, _ = plain.reset(seed=0)
    obs, _ = env.reset(seed=0)
    assert np.array_equal(obs, clean) and not env.last_mask.any()  # a clean reset reading
    masks = []
    for action in _actions(env, 40):
        clean = plain.step(action)[0]
        obs = env.step(action)[0]
        mask = env.last_mask
        assert obs.dtype == clean.dtype
        assert np.array_equal(obs[~mask], clean[~mask])
        assert np.array_equal(obs[mask], np.zeros(mask.sum()))
        masks.append(mask.copy())
    masks = np.stack(masks)
    assert 0 < masks.mean() < 0.9
    if not per_entry:
        assert (masks.all(axis=1) | ~masks.any(axis=1)).all()
    for column in masks.T:
        assert all(run % 2 == 0 for run in _fault_runs(column))


@pytest.mark.parametrize("env_id", WALKERS)
def test_dropped_observations_can_hold_the_last_value(env_id):
    plain = _make(env_id)
    env = DroppedObservations(_make(env_id), 0.3, steps=3, fill="last")
    plain.reset(seed=0)
    previous, _ = env.reset(seed=0)
    held = 0
    for action in _actions(env, 40):
        clean = plain.step(action)[0]
        obs = env.step(action)[0]
        mask = env.last_mask
        assert np.array_equal(obs[~mask], clean[~mask])
        assert np.array_equal(obs[mask], previous[mask])
        held += int(mask.sum())
        previous = obs
    assert held > 0


def test_dropped_observations_on_dict_observations_and_seeding():
    from terl_wrappers.envs.factory import register_dm_control

    register_dm_control()
    env = DroppedObservations(gym.make(DMC), 0.5, seed=0)
    obs, _ = env.reset()
    obs = env.step(np.zeros(6))[0]
    assert env.last_mask.keys() == obs.keys()
    assert any(mask.any() for mask in env.last_mask.values())
    for key, mask in env.last_mask.items():
        assert np.array_equal(obs[key][mask], np.zeros(mask.sum()))

    def run(seed: int | None, wrapper_seed: int | None = None) -> np.ndarray:
        return _episode(DroppedObservations(_make(WALKER2D), 0.2, seed=wrapper_seed), seed)

    assert np.array_equal(run(1), run(1))
    assert not np.array_equal(run(1), run(2))
    assert np.array_equal(run(None, 4), run(None, 4))


# ------------------------------------------------------------------------ checker and arguments
NEW_WRAPPERS = {
    "FrictionScale": lambda env: FrictionScale(env, 0.5),
    "ActuatorStrength": lambda env: ActuatorStrength(env, 0.5),
    "GravityScale": lambda env: GravityScale(env, 1.5),
    "RandomPush": lambda env: RandomPush(env, relative_force=0.3, probability=0.2),
    "ActionDelay": lambda env: ActionDelay(env, 2),
    "DroppedActions": lambda env: DroppedActions(env, 0.2),
    "StuckActions": lambda env: StuckActions(env, 0.2),
    "DroppedObservations": lambda env: DroppedObservations(env, 0.2),
}


@pytest.mark.parametrize("name", NEW_WRAPPERS)
def test_new_wrappers_pass_the_env_checker(name):
    env = NEW_WRAPPERS[name](_make(WALKER2D))
    with pytest.warns(UserWarning):  # check_env warns that the env is wrapped
        check_env(env, skip_render_check=True)
    assert env.spec.additional_wrappers[-1].name == name  # recorded constructor arguments


@pytest.mark.parametrize("wrapper", [FrictionScale, ActuatorStrength, GravityScale])
@pytest.mark.parametrize(
    ("scale", "error"),
    [(-1.0, ValueError), (math.nan, ValueError), (math.inf, ValueError), (True, TypeError)],
)
def test_physics_wrappers_reject_bad_scales(wrapper, scale, error):
    with pytest.raises(error, match="scale"):
        wrapper(gym.make(WALKER2D), scale)


def test_zero_scales_are_refused_where_they_make_no_sense():
    for wrapper in (FrictionScale, ActuatorStrength):
        with pytest.raises(ValueError, match="scale must be > 0"):
            wrapper(gym.make(WALKER2D), 0.0)


@pytest.mark.parametrize(
    "build",
    [
        lambda env: FrictionScale(env, 0.5),
        lambda env: ActuatorStrength(env, 0.5),
        lambda env: GravityScale(env, 0.5),
        lambda env: RandomPush(env, 1.0, period=1),
    ],
)
def test_physics_wrappers_need_mujoco(build):
    with pytest.raises(TypeError, match="needs a MuJoCo environment"):
        build(gym.make("Pendulum-v1"))


@pytest.mark.parametrize(
    ("build", "error", "match"),
    [
        (lambda env: ActionDelay(env, -1), ValueError, "steps"),
        (lambda env: ActionDelay(env, 1.0), TypeError, "steps"),
        (lambda env: ActionDelay(env, 1, initial_action=[2.0] * 6), ValueError, "initial_action"),
        (lambda env: ActionDelay(env, 1, initial_action=[0.0] * 5), ValueError, "initial_action"),
        (lambda env: DroppedActions(env, 1.5), ValueError, "probability"),
        (lambda env: DroppedActions(env, "0.1"), TypeError, "probability"),
        (lambda env: DroppedActions(env, 0.1, steps=0), ValueError, "steps"),
        (lambda env: DroppedActions(env, 0.1, per_entry=1), TypeError, "per_entry"),
        (lambda env: StuckActions(env, -0.1), ValueError, "probability"),
        (lambda env: StuckActions(env, 0.1, steps=True), TypeError, "steps"),
        (lambda env: StuckActions(env, 0.1, seed=-2), ValueError, "seed"),
        (lambda env: DroppedObservations(env, math.nan), ValueError, "probability"),
        (lambda env: DroppedObservations(env, 0.1, fill="mean"), ValueError, "fill"),
        (lambda env: DroppedObservations(env, 0.1, steps=0), ValueError, "steps"),
        (lambda env: DroppedObservations(env, 0.1, per_entry="yes"), TypeError, "per_entry"),
    ],
)
def test_fault_wrappers_reject_bad_arguments(build, error, match):
    with pytest.raises(error, match=match):
        build(gym.make(WALKER2D))


def test_fault_wrappers_reject_unsupported_spaces():
    for wrapper in (ActionDelay, DroppedActions, StuckActions):
        argument = 1 if wrapper is ActionDelay else 0.1
        with pytest.raises(TypeError, match="Box action space"):
            wrapper(gym.make("CartPole-v1"), argument)
    with pytest.raises(TypeError, match="floating-point Box"):
        DroppedObservations(gym.make("FrozenLake-v1"), 0.1)


def test_old_and_new_wrappers_stack_on_one_env():
    """Every wrapper of the family on one env: the physics ones compose, nothing is compounded."""
    env = _make(WALKER2D)
    model, _ = _physics(env)
    before = _snapshot(model)
    stack = MassScale(env, 1.25)
    for build in NEW_WRAPPERS.values():
        stack = build(stack)
    stack = ObservationNoise(ActionNoise(stack, 0.1), 0.01)
    first = _episode(stack, 0)
    assert np.array_equal(first, _episode(stack, 0))
    assert np.array_equal(model.geom_friction, 0.5 * before["geom_friction"])
    assert np.array_equal(model.opt.gravity, 1.5 * before["opt.gravity"])
    assert np.array_equal(model.body_mass[1:], 1.25 * before["body_mass"][1:])
    stack.close()
    _assert_same(before, _snapshot(model))
