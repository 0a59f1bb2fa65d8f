"""Tests of the perturbation wrappers on real MuJoCo physics (dm_control, Gymnasium MuJoCo, H1)."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from terl_wrappers import ActionNoise, MassScale, ObservationNoise, make_env
from terl_wrappers.envs.h1_walk import H1ModelUnavailableError


def _model(env: gym.Env[Any, Any]) -> mujoco.MjModel:
    base = env.unwrapped
    if hasattr(base, "_env"):
        return base._env.physics.model.ptr
    return base.model


def _snapshot(model: mujoco.MjModel) -> dict[str, Any]:
    arrays = {
        name: np.array(getattr(model, name), copy=True)
        for name in dir(model)
        if not name.startswith("_") and isinstance(getattr(model, name, None), np.ndarray)
    }
    stat = model.stat
    arrays["stat"] = (stat.meaninertia, stat.meanmass, stat.meansize, stat.extent, *stat.center)
    return arrays


def _assert_same(before: dict[str, Any], after: dict[str, Any]) -> None:
    assert before.keys() == after.keys()
    for name in before:
        assert np.array_equal(before[name], after[name], equal_nan=True), name


def _make(env_id: str) -> gym.Env[Any, Any]:
    try:
        return make_env(env_id, max_episode_steps=20)
    except H1ModelUnavailableError as err:  # pragma: no cover - depends on the machine
        pytest.skip(f"no Menagerie H1 here: {err}")


# ------------------------------------------------------------------------------------ MassScale
@pytest.mark.parametrize(
    "env_id", ["dm_control/cheetah-run-v0", "HalfCheetah-v5", "terl/H1Walk-v0"]
)
def test_mass_scale_scales_every_movable_body_exactly_and_restores_the_model_bit_for_bit(env_id):
    env = _make(env_id)
    model = _model(env)
    before = _snapshot(model)
    movable = [i for i in range(1, model.nbody) if model.body_weldid[i] != 0]
    assert movable, "the robot must have bodies to scale"

    wrapped = MassScale(env, 1.5)
    assert _model(wrapped) is model
    assert wrapped.scaled_bodies == tuple(model.body(i).name for i in movable)
    assert np.array_equal(model.body_mass[movable], 1.5 * before["body_mass"][movable])
    assert np.array_equal(model.body_inertia[movable], 1.5 * before["body_inertia"][movable])
    static = [i for i in range(model.nbody) if i not in movable]  # world body and welded ones
    assert 0 in static
    assert np.array_equal(model.body_mass[static], before["body_mass"][static])
    assert np.array_equal(model.body_inertia[static], before["body_inertia"][static])
    # Derived constants follow the masses (mj_setConst); geometric statistics are kept.
    root = movable[0]
    assert model.body_subtreemass[root] == pytest.approx(1.5 * before["body_subtreemass"][root])
    assert model.stat.meanmass == pytest.approx(1.5 * before["stat"][1])
    assert model.stat.extent == before["stat"][3]
    assert np.array_equal(wrapped.original_masses, before["body_mass"])

    wrapped.reset(seed=0)
    wrapped.step(wrapped.action_space.sample())
    assert np.array_equal(model.body_mass[movable], 1.5 * before["body_mass"][movable])

    wrapped.restore()
    assert not wrapped.applied
    _assert_same(before, _snapshot(model))
    wrapped.restore()  # idempotent
    _assert_same(before, _snapshot(model))
    wrapped.reapply()
    assert np.array_equal(model.body_mass[movable], 1.5 * before["body_mass"][movable])
    wrapped.restore()
    env.close()


def test_mass_scale_changes_the_dynamics_and_close_restores():
    def rollout(env: gym.Env[Any, Any]) -> np.ndarray:
        env.reset(seed=0)
        action = np.full(env.action_space.shape, 0.5, dtype=np.float32)
        return np.stack([env.step(action)[0] for _ in range(15)])

    plain = rollout(make_env("dm_control/cheetah-run-v0"))
    heavy = rollout(MassScale(make_env("dm_control/cheetah-run-v0"), 1.5))
    light = rollout(MassScale(make_env("dm_control/cheetah-run-v0"), 0.5))
    assert not np.allclose(plain, heavy) and not np.allclose(plain, light)

    env = make_env("HalfCheetah-v5")
    before = _snapshot(env.unwrapped.model)
    wrapped = MassScale(env, 0.75)
    assert not np.array_equal(env.unwrapped.model.body_mass, before["body_mass"])
    wrapped.close()  # Gymnasium's MuJoCo envs keep their model after close
    _assert_same(before, _snapshot(env.unwrapped.model))


def test_mass_scale_is_re_applied_after_a_dmc_reset_that_resets_or_rebuilds_the_physics():
    from dm_control.suite import cheetah

    env = make_env("dm_control/cheetah-run-v0")
    physics = env.unwrapped._env.physics
    original = physics.model.body_mass.copy()
    wrapped = MassScale(env, 1.25)
    scaled = physics.model.body_mass.copy()
    assert np.array_equal(scaled[1:], 1.25 * original[1:])

    wrapped.reset(seed=0)  # dm_control's suite keeps its model across resets
    assert np.array_equal(physics.model.body_mass, scaled)

    physics.model.body_mass[:] = original  # a task that resets the masses on reset
    wrapped.reset(seed=1)
    assert np.array_equal(physics.model.body_mass, scaled)

    xml, assets = cheetah.get_model_and_assets()
    old_model = physics.model.ptr
    physics.reload_from_xml_string(xml, assets)  # a rebuilt physics: a fresh, unscaled model
    assert physics.model.ptr is not old_model
    assert np.array_equal(physics.model.body_mass, original)
    wrapped.reset(seed=2)
    assert np.array_equal(physics.model.body_mass[1:], 1.25 * original[1:])
    assert physics.model.body_mass[0] == original[0]
    wrapped.restore()
    assert np.array_equal(physics.model.body_mass, original)


def test_mass_scale_named_bodies():
    env = make_env("HalfCheetah-v5")
    model = env.unwrapped.model
    masses = model.body_mass.copy()
    wrapped = MassScale(env, 2.0, bodies=["torso"])
    torso = model.body("torso").id
    assert wrapped.scaled_bodies == ("torso",)
    assert model.body_mass[torso] == 2.0 * masses[torso]
    others = np.arange(model.nbody) != torso
    assert np.array_equal(model.body_mass[others], masses[others])
    wrapped.restore()
    with pytest.raises(ValueError, match="no body named 'tail'"):
        MassScale(env, 2.0, bodies=["tail"])
    with pytest.raises(ValueError, match="world body"):
        MassScale(env, 2.0, bodies=["world"])
    with pytest.raises(TypeError, match="sequence of body names"):
        MassScale(env, 2.0, bodies="torso")


def _rollout(env: gym.Env[Any, Any], steps: int = 10) -> np.ndarray:
    env.reset(seed=0)
    action = np.full(env.action_space.shape, 0.5, dtype=np.float32)
    return np.stack([env.step(action)[0] for _ in range(steps)])


def test_stacked_mass_scales_multiply_relative_to_the_original_over_any_number_of_resets():
    env = make_env("dm_control/walker-walk-v0")
    model = _model(env)
    before = _snapshot(model)
    torso = model.body("torso").id
    stacked = MassScale(MassScale(env, 2.0), 2.0)
    for seed in range(5):  # compounded 16x, 64x, ... on every reset before
        stacked.reset(seed=seed)
        assert model.body_mass[torso] == 4.0 * before["body_mass"][torso]
        assert np.array_equal(model.body_mass[1:], 4.0 * before["body_mass"][1:])
        assert np.array_equal(model.body_inertia[1:], 4.0 * before["body_inertia"][1:])
    assert np.array_equal(stacked.original_masses, before["body_mass"])
    stacked_model = _snapshot(model)
    stacked_run = _rollout(stacked)
    stacked.close()
    _assert_same(before, _snapshot(model))

    # The same model and the same physics as one wrapper of 4x.
    single = MassScale(make_env("dm_control/walker-walk-v0"), 4.0)
    _assert_same(stacked_model, _snapshot(_model(single)))
    assert np.array_equal(stacked_run, _rollout(single))

    # Restoring the outer wrapper leaves the inner one's scale.
    inner = MassScale(make_env("HalfCheetah-v5"), 1.5)
    masses = inner.original_masses
    outer = MassScale(inner, 0.5)
    assert np.array_equal(_model(outer).body_mass[1:], masses[1:] * 0.75)
    outer.restore()
    assert np.array_equal(_model(outer).body_mass[1:], masses[1:] * 1.5)


def test_two_mass_scales_of_one_env_each_scale_the_original_masses():
    env = make_env("dm_control/walker-walk-v0")
    model = _model(env)
    before = _snapshot(model)
    first = MassScale(env, 2.0)
    second = MassScale(env, 3.0)  # the first is not closed: it compounded to 6x before
    assert np.array_equal(model.body_mass[1:], 3.0 * before["body_mass"][1:])
    assert np.array_equal(second.original_masses, before["body_mass"])
    for seed in range(3):
        for wrapper, scale in ((first, 2.0), (second, 3.0)):
            wrapper.reset(seed=seed)  # each writes the original masses times its own scale
            assert np.array_equal(model.body_mass[1:], scale * before["body_mass"][1:])
            assert np.array_equal(model.body_inertia[1:], scale * before["body_inertia"][1:])
    second.restore()
    first.restore()
    _assert_same(before, _snapshot(model))


@pytest.mark.parametrize(
    ("scale", "error"),
    [
        (0.0, ValueError),
        (-1.0, ValueError),
        (math.nan, ValueError),
        (math.inf, ValueError),
        (True, TypeError),
        ("2", TypeError),
    ],
)
def test_mass_scale_rejects_bad_scales(scale, error):
    with pytest.raises(error, match="scale"):
        MassScale(gym.make("HalfCheetah-v5"), scale)


def test_mass_scale_needs_mujoco_physics():
    with pytest.raises(TypeError, match="MuJoCo environment"):
        MassScale(gym.make("Pendulum-v1"), 1.5)


# --------------------------------------------------------------------------------- noise wrappers
class RecordingEnv(gym.Env[Any, np.ndarray]):
    """Constant observations; remembers every action it receives."""

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self, observation_space: spaces.Space[Any] | None = None) -> None:
        self.action_space = spaces.Box(
            np.array([-1.0, 0.0, -0.5], dtype=np.float32),
            np.array([1.0, 4.0, 0.5], dtype=np.float32),
        )
        self.observation_space = observation_space or spaces.Box(
            -np.inf, np.inf, shape=(4,), dtype=np.float32
        )
        self.actions: list[np.ndarray] = []

    def _obs(self) -> Any:
        space = self.observation_space
        if isinstance(space, spaces.Dict):
            return {
                k: np.zeros(s.shape, s.dtype) if isinstance(s, spaces.Box) else 1
                for k, s in space.spaces.items()
            }
        return np.zeros(space.shape, space.dtype)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action: np.ndarray):
        self.actions.append(np.array(action, copy=True))
        return self._obs(), 0.0, False, False, {}


def test_action_noise_has_the_documented_scale_per_dimension():
    env = RecordingEnv()
    wrapped = ActionNoise(env, 0.05)
    wrapped.reset(seed=0)
    center = np.array([0.0, 2.0, 0.0], dtype=np.float32)
    for _ in range(4000):
        wrapped.step(center)
    noise = np.stack(env.actions) - center
    half_range = np.array([1.0, 2.0, 0.5])
    assert np.allclose(noise.mean(axis=0), 0.0, atol=4 * 0.05 * half_range / math.sqrt(4000))
    assert np.allclose(noise.std(axis=0), 0.05 * half_range, rtol=0.05)
    assert env.actions[-1].dtype == np.float32
    assert np.allclose(wrapped.last_noise, noise[-1], atol=1e-6)


def test_action_noise_clips_to_the_bounds_and_zero_sigma_is_the_identity():
    env = RecordingEnv()
    wrapped = ActionNoise(env, 3.0, seed=0)
    wrapped.reset()
    for _ in range(500):
        wrapped.step(env.action_space.high)
    actions = np.stack(env.actions)
    assert (actions >= env.action_space.low).all() and (actions <= env.action_space.high).all()
    assert (actions == env.action_space.high).any() and (actions < env.action_space.high).any()

    env = RecordingEnv()
    wrapped = ActionNoise(env, 0.0, seed=0)
    wrapped.reset()
    wrapped.step(np.array([0.3, 1.0, -0.2], dtype=np.float32))
    assert np.array_equal(env.actions[0], np.array([0.3, 1.0, -0.2], dtype=np.float32))


def test_observation_noise_statistics_dtype_and_bounds():
    wrapped = ObservationNoise(RecordingEnv(), 0.08)
    obs, _ = wrapped.reset(seed=0)
    samples = [obs] + [wrapped.step(np.zeros(3, np.float32))[0] for _ in range(2999)]
    samples = np.stack(samples)
    assert samples.dtype == np.float32
    assert np.allclose(samples.mean(axis=0), 0.0, atol=4 * 0.08 / math.sqrt(3000))
    assert np.allclose(samples.std(axis=0), 0.08, rtol=0.05)

    bounded = RecordingEnv(spaces.Box(-0.01, 0.01, shape=(3,), dtype=np.float64))
    wrapped = ObservationNoise(bounded, 1.0, seed=0)
    obs, _ = wrapped.reset()
    assert obs.dtype == np.float64 and wrapped.observation_space.contains(obs)
    assert np.abs(obs).max() == 0.01


def test_observation_noise_on_dict_observations_perturbs_box_leaves_only():
    space = spaces.Dict(
        {
            "position": spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64),
            "mode": spaces.Discrete(3),
            "count": spaces.Box(0, 10, shape=(1,), dtype=np.int64),
        }
    )
    wrapped = ObservationNoise(RecordingEnv(space), 0.1, seed=0)
    obs, _ = wrapped.reset()
    assert obs["mode"] == 1 and np.array_equal(obs["count"], [0])
    assert obs["position"].dtype == np.float64 and np.all(obs["position"] != 0)
    obs = wrapped.step(np.zeros(3, np.float32))[0]
    assert obs["mode"] == 1 and np.all(obs["position"] != 0)


def test_dmc_dict_observations_get_noise():
    from terl_wrappers.envs.factory import register_dm_control

    register_dm_control()
    env = gym.make("dm_control/cheetah-run-v0")
    clean, _ = env.reset(seed=0)
    noisy, _ = ObservationNoise(gym.make("dm_control/cheetah-run-v0"), 0.05).reset(seed=0)
    assert clean.keys() == noisy.keys()
    for key in clean:
        assert 0 < np.abs(noisy[key] - clean[key]).max() < 0.05 * 8


@pytest.mark.parametrize("wrapper", [ActionNoise, ObservationNoise])
def test_noise_is_seeded_by_reset_and_by_the_constructor(wrapper):
    def draws(env: gym.Env[Any, Any], seed: int | None) -> np.ndarray:
        """The reset observation, then what the noise did on 5 steps (action or observation)."""
        out = [np.asarray(env.reset(seed=seed)[0], dtype=np.float64).ravel()]
        for _ in range(5):
            obs = env.step(np.zeros(3, np.float32))[0]
            seen = env.unwrapped.actions[-1] if wrapper is ActionNoise else obs
            out.append(np.asarray(seen, dtype=np.float64).ravel())
        return np.concatenate(out)

    first = draws(wrapper(RecordingEnv(), 0.1), seed=7)
    assert np.array_equal(first, draws(wrapper(RecordingEnv(), 0.1), seed=7))
    assert not np.array_equal(first, draws(wrapper(RecordingEnv(), 0.1), seed=8))
    by_constructor = draws(wrapper(RecordingEnv(), 0.1, seed=7), seed=None)
    assert np.array_equal(by_constructor, draws(wrapper(RecordingEnv(), 0.1, seed=7), seed=None))
    assert not np.array_equal(by_constructor, draws(wrapper(RecordingEnv(), 0.1, seed=8), None))


def test_action_and_observation_noise_with_one_seed_draw_independent_streams():
    env = RecordingEnv()
    stacked = ObservationNoise(ActionNoise(env, 0.1), 0.1)
    obs, _ = stacked.reset(seed=3)
    stacked.step(np.zeros(3, np.float32))
    action_noise = env.actions[0] - np.zeros(3)
    assert not np.allclose(action_noise / np.array([1.0, 2.0, 0.5]) / 0.1, obs[:3] / 0.1)


@pytest.mark.parametrize("wrapper", [ActionNoise, ObservationNoise])
def test_noise_wrappers_pass_the_env_checker(wrapper):
    for env in (
        wrapper(gym.make("Pendulum-v1"), 0.1),
        wrapper(make_env("dm_control/cheetah-run-v0", max_episode_steps=10), 0.1),
    ):
        with pytest.warns(UserWarning):  # check_env warns that the env is wrapped
            check_env(env, skip_render_check=True)


@pytest.mark.parametrize("wrapper", [ActionNoise, ObservationNoise])
@pytest.mark.parametrize(
    ("sigma", "error"),
    [
        (-0.1, ValueError),
        (math.nan, ValueError),
        (math.inf, ValueError),
        (True, TypeError),
        ("0.1", TypeError),
    ],
)
def test_noise_wrappers_reject_bad_sigmas(wrapper, sigma, error):
    with pytest.raises(error, match="sigma"):
        wrapper(RecordingEnv(), sigma)


def test_noise_wrappers_reject_unsupported_spaces_and_seeds():
    with pytest.raises(TypeError, match="Box action space"):
        ActionNoise(gym.make("CartPole-v1"), 0.1)
    unbounded = RecordingEnv()
    unbounded.action_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
    with pytest.raises(ValueError, match="finite"):
        ActionNoise(unbounded, 0.1)
    with pytest.raises(TypeError, match="floating-point Box"):
        ObservationNoise(RecordingEnv(spaces.Discrete(4)), 0.1)
    with pytest.raises(ValueError, match="seed"):
        ActionNoise(RecordingEnv(), 0.1, seed=-1)
