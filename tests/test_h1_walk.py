"""Tests of the H1 Walk task (``terl/H1Walk-v0``) on real MuJoCo physics."""

from __future__ import annotations

import math
import os
import pickle
import warnings
from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import terl_wrappers.envs  # noqa: F401 (registers terl/H1Walk-v0)
from terl_wrappers import TrajectoryEntropyWrapper, make_env
from terl_wrappers.envs.h1_walk import (
    ACTUATOR_GAINS,
    HIP_PITCH_RANGE,
    KEYFRAME_QPOS,
    H1WalkEnv,
)

# Every test here runs the model; those that need none are in test_h1_walk_no_model.py.
pytestmark = pytest.mark.requires("h1")


@pytest.fixture
def env() -> Iterator[H1WalkEnv]:
    env = H1WalkEnv()
    yield env
    env.close()


def hold_keyframe_action(env: H1WalkEnv) -> np.ndarray:
    """The action whose position targets are the keyframe's joint angles."""
    return env.ctrl_to_action(KEYFRAME_QPOS[7:])


# ------------------------------------------------------------------ independent re-implementation
def tol(
    x: np.ndarray | float,
    lower: float,
    upper: float,
    margin: float,
    sigmoid: str,
    value_at_margin: float,
) -> np.ndarray:
    """dm_control's ``tolerance`` for the task's three sigmoids, written from its formulas."""
    x = np.asarray(x, dtype=np.float64)
    distance = np.where(x < lower, lower - x, np.where(x > upper, x - upper, 0.0)) / margin
    if sigmoid == "gaussian":
        scale = math.sqrt(-2.0 * math.log(value_at_margin))
        value = np.exp(-0.5 * (distance * scale) ** 2)
    elif sigmoid == "linear":
        scaled = distance * (1.0 - value_at_margin)
        value = np.where(np.abs(scaled) < 1.0, 1.0 - scaled, 0.0)
    elif sigmoid == "quadratic":
        scaled = distance * math.sqrt(1.0 - value_at_margin)
        value = np.where(np.abs(scaled) < 1.0, 1.0 - scaled**2, 0.0)
    else:
        raise ValueError(sigmoid)
    return np.where(distance == 0.0, 1.0, value)


def hand_computed_terms(
    env: H1WalkEnv, qpos: np.ndarray, qvel: np.ndarray, ctrl: np.ndarray
) -> tuple[dict[str, float], np.ndarray]:
    """Reward terms of a state, from a fresh MjData and quantities the env does not read."""
    import mujoco

    model = env.model
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:], data.ctrl[:] = qpos, qvel, ctrl
    mujoco.mj_forward(model, data)

    _, x, y, _ = data.body("torso_link").xquat
    torso_upright = 1.0 - 2.0 * (x * x + y * y)  # z component of the torso's z axis
    head_height = data.body("torso_link").xpos[2] + 0.7 * torso_upright
    # The pelvis subtree is the whole robot: mass-weighted mean of every body's COM velocity.
    velocity = np.zeros(6)
    momentum = np.zeros(3)
    for body in range(1, model.nbody):
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, velocity, 0)
        momentum += model.body_mass[body] * velocity[3:]
    com_velocity_x = momentum[0] / model.body_mass[1:].sum()
    # Position actuator force, clamped to the force limit.
    joint_ids = model.actuator_trnid[:, 0]
    q, qd = data.qpos[model.jnt_qposadr[joint_ids]], data.qvel[model.jnt_dofadr[joint_ids]]
    kp, kv = model.actuator_gainprm[:, 0], -model.actuator_biasprm[:, 2]
    lo, hi = model.actuator_forcerange.T
    force = np.clip(kp * (ctrl - q) - kv * qd, lo, hi)

    terms = {
        "standing": float(tol(head_height, 1.65, math.inf, 1.65 / 4, "gaussian", 0.1)),
        "upright": float(tol(torso_upright, 0.9, math.inf, 1.9, "linear", 0.0)),
        "small_control": (4.0 + float(tol(force, 0.0, 0.0, 10.0, "quadratic", 0.0).mean())) / 5,
        "move": (5.0 * float(tol(com_velocity_x, 1.0, math.inf, 1.0, "linear", 0.0)) + 1.0) / 6,
        "head_height": float(head_height),
        "torso_upright": float(torso_upright),
        "com_velocity_x": float(com_velocity_x),
    }
    return terms, force


# ---------------------------------------------------------------------------------------- tests
def test_spaces_and_dtypes(env: H1WalkEnv) -> None:
    assert env.observation_space.shape == (51,)
    assert env.observation_space.dtype == np.float64
    assert env.action_space.shape == (19,)
    assert env.action_space.dtype == np.float32
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    obs, info = env.reset(seed=0)
    assert obs.shape == (51,) and obs.dtype == np.float64
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (51,) and obs.dtype == np.float64
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert set(info) == {
        "standing",
        "upright",
        "small_control",
        "move",
        "head_height",
        "torso_upright",
        "com_velocity_x",
    }
    np.testing.assert_array_equal(obs, np.concatenate([env.data.qpos, env.data.qvel]))


def test_model_is_humanoidbench_h1(env: H1WalkEnv) -> None:
    model = env.model
    assert (model.nq, model.nv, model.nu) == (26, 25, 19)
    assert model.opt.timestep == pytest.approx(0.002)
    assert env.dt == pytest.approx(0.02)
    assert env.metadata["render_fps"] == 50
    for i in range(model.nu):
        actuator = model.actuator(i)
        joint = model.joint(int(actuator.trnid[0]))
        assert actuator.name == joint.name
        kp, kv, force_limit = ACTUATOR_GAINS[
            joint.name.removeprefix("left_").removeprefix("right_")
        ]
        # A position actuator: force = kp * ctrl - kp * q - kv * qdot.
        assert actuator.gaintype[0] == 0 and actuator.biastype[0] == 1
        np.testing.assert_allclose(actuator.gainprm[:1], [kp])
        np.testing.assert_allclose(actuator.biasprm[:3], [0.0, -kp, -kv])
        np.testing.assert_allclose(actuator.forcerange, [-force_limit, force_limit])
        assert actuator.forcelimited[0] and actuator.ctrllimited[0]
        np.testing.assert_allclose(actuator.ctrlrange, joint.range)
    for side in ("left", "right"):
        np.testing.assert_allclose(model.joint(f"{side}_hip_pitch").range, HIP_PITCH_RANGE)
    np.testing.assert_allclose(model.actuator("torso").biasprm[1:3], [-300.0, -6.0])
    np.testing.assert_allclose(model.actuator("left_elbow").forcerange, [-18.0, 18.0])
    np.testing.assert_allclose(model.site("head").pos, [0.0, 0.0, 0.7])
    assert model.site("head").bodyid[0] == model.body("torso_link").id
    assert model.geom("floor").type[0] == 0  # mjGEOM_PLANE
    np.testing.assert_allclose(model.key("home").qpos, KEYFRAME_QPOS)


def test_reset_is_keyframe_plus_small_noise(env: H1WalkEnv) -> None:
    obs, _ = env.reset(seed=3)
    qpos, qvel = obs[:26], obs[26:]
    noise = qpos - KEYFRAME_QPOS
    assert np.abs(noise).max() <= 0.01 + 1e-4  # + the renormalization of the quaternion
    assert np.abs(noise).max() > 1e-3  # the noise is there
    assert np.linalg.norm(qpos[3:7]) == pytest.approx(1.0)
    np.testing.assert_array_equal(qvel, 0.0)


def test_standing_keyframe_scores_standing_and_upright(env: H1WalkEnv) -> None:
    _, info = env.reset(seed=0)
    assert info["standing"] == pytest.approx(1.0, abs=1e-6)
    assert info["upright"] == pytest.approx(1.0, abs=1e-6)
    assert info["move"] == pytest.approx(1 / 6)  # still: only the constant part of move
    assert info["head_height"] == pytest.approx(0.98 + 0.7, abs=0.03)
    hold = hold_keyframe_action(env)
    np.testing.assert_allclose(env.action_to_ctrl(hold), KEYFRAME_QPOS[7:], atol=1e-6)
    for _ in range(10):  # 0.2 s holding the pose: still standing, not walking
        _, reward, terminated, _, info = env.step(hold)
        assert not terminated
        assert info["standing"] > 0.98 and info["upright"] > 0.98
        assert info["small_control"] > 0.9
        assert info["move"] < 0.25 and reward < 0.25


def steps_until_terminated(env: H1WalkEnv, shove: bool, limit: int = 200) -> int:
    """Control steps holding the keyframe pose until termination (``limit + 1`` if none)."""
    env.reset(seed=0)
    if shove:
        env.data.qvel[1] = 4.0  # a hard sideways shove of the whole robot
        env.data.qvel[3] = 6.0  # and a roll
    hold = hold_keyframe_action(env)
    for steps in range(1, limit + 1):
        obs, reward, terminated, _, info = env.step(hold)
        assert terminated == (obs[2] < 0.2)
        if terminated:
            assert info["standing"] < 0.01 and reward < 0.01
            return steps
    return limit + 1


def test_pushed_over_robot_terminates(env: H1WalkEnv) -> None:
    pushed = steps_until_terminated(env, shove=True)
    assert 5 < pushed <= 60  # it falls, from a start that was not terminated
    # Holding the pose with PD control alone does not balance the H1 for long either, but the
    # shove makes it fall clearly sooner than from the same unpushed start.
    assert steps_until_terminated(env, shove=False) > pushed + 20


def test_reward_terms_match_hand_computation(env: H1WalkEnv) -> None:
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    checked = 0
    for step in range(40):
        action = (0.3 * rng.standard_normal(19)).clip(-1, 1).astype(np.float32)
        obs, reward, terminated, _, info = env.step(action)
        if step % 8 == 7:
            terms, force = hand_computed_terms(env, obs[:26], obs[26:], env.data.ctrl.copy())
            np.testing.assert_allclose(env.data.actuator_force, force, rtol=1e-9, atol=1e-9)
            for key, value in terms.items():
                assert info[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
            product = terms["small_control"] * terms["standing"] * terms["upright"]
            assert reward == pytest.approx(product * terms["move"], rel=1e-9)
            checked += 1
        if terminated:
            break
    assert checked >= 3
    assert 0.0 <= reward <= 1.0


def test_fast_forward_motion_earns_move(env: H1WalkEnv) -> None:
    env.reset(seed=0)
    env.data.qvel[0] = 1.5  # the whole robot moving forward faster than the 1 m/s target
    _, _, _, _, info = env.step(hold_keyframe_action(env))
    assert info["com_velocity_x"] > 1.0
    assert info["move"] == pytest.approx(1.0)


def test_seeded_resets_are_reproducible(env: H1WalkEnv) -> None:
    obs_a, _ = env.reset(seed=42)
    action = env.action_space.sample()
    step_a = env.step(action)[0]
    other = H1WalkEnv()
    obs_b, _ = other.reset(seed=42)
    step_b = other.step(action)[0]
    other.close()
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(step_a, step_b)
    obs_c, _ = env.reset(seed=43)
    assert not np.allclose(obs_a, obs_c)
    obs_d, _ = env.reset()  # unseeded: continues the stream, a new start
    assert not np.allclose(obs_c, obs_d)


def test_passes_gymnasium_env_checker(env: H1WalkEnv) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # MuJoCo observations are unbounded; Gymnasium warns about that for its own MuJoCo envs too.
    other = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert other == []


def test_rgb_array_render() -> None:
    env = H1WalkEnv(render_mode="rgb_array", width=96, height=64)
    env.reset(seed=0)
    import mujoco

    try:
        frame = env.render()
    except (mujoco.FatalError, ImportError, OSError, RuntimeError) as err:  # no OpenGL backend
        env.close()
        pytest.skip(
            f"offscreen rendering unavailable (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {err}"
        )
    env.step(env.action_space.sample())
    frame2 = env.render()
    env.close()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # a scene, not a blank image
    assert frame2.shape == frame.shape


def test_render_without_mode_returns_none(env: H1WalkEnv) -> None:
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render mode"):
        assert env.render() is None


def test_make_env_and_gym_make() -> None:
    env = make_env("terl/H1Walk-v0", seed=0)
    assert env.spec is not None and env.spec.max_episode_steps == 1000
    assert isinstance(env.unwrapped, H1WalkEnv)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (51,) and obs.dtype == np.float32
    obs, reward, _, _, info = env.step(env.action_space.sample())
    assert obs.dtype == np.float32 and math.isfinite(reward) and "standing" in info
    env.close()
    raw = gym.make("terl/H1Walk-v0")
    assert raw.observation_space.dtype == np.float64
    raw.close()


def test_trajectory_entropy_wrapper_on_h1() -> None:
    env = TrajectoryEntropyWrapper(
        gym.make("terl/H1Walk-v0"),
        alpha=1e-3,
        learning_starts=100,
        batch_size=32,
        hidden_dim=32,
        latent_dim=8,
        seed=0,
    )
    env.reset(seed=0)
    env.action_space.seed(0)
    bonuses = []
    for _ in range(300):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert math.isfinite(reward) and math.isfinite(info["terl_raw_reward"])
        assert reward == pytest.approx(info["terl_raw_reward"] + info["terl_bonus"])
        bonuses.append(info["terl_bonus"])
        if terminated or truncated:
            env.reset()
    assert np.all(np.isfinite(bonuses)) and np.any(np.asarray(bonuses) != 0.0)
    env.close()


def test_mass_scale_changes_dynamics() -> None:
    envs = [H1WalkEnv(), H1WalkEnv()]
    envs[1].model.body_mass[:] *= 1.5
    action = hold_keyframe_action(envs[0])
    finals = []
    for env in envs:
        env.reset(seed=0)
        for _ in range(20):
            obs = env.step(action)[0]
        finals.append(obs)
        env.close()
    assert np.abs(finals[0] - finals[1]).max() > 1e-3


def test_pickles(env: H1WalkEnv) -> None:
    clone = pickle.loads(pickle.dumps(env))
    obs_a, _ = env.reset(seed=5)
    obs_b, _ = clone.reset(seed=5)
    np.testing.assert_array_equal(obs_a, obs_b)
    clone.close()


def test_step_checks_the_action(env: H1WalkEnv) -> None:
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(18, dtype=np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(19, np.nan, dtype=np.float32))
