"""The wrapper's contract at its edges: bounded actions, normalizers outside, distinct seeds."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

from terl_wrappers import TrajectoryEntropyVectorWrapper, TrajectoryEntropyWrapper


def pendulum() -> gym.Env:
    return gym.make("Pendulum-v1", max_episode_steps=20)


def test_an_action_space_without_finite_bounds_is_refused_saying_what_to_do():
    clipped = gym.wrappers.ClipAction(pendulum())  # shows Box(-inf, inf)
    with pytest.raises(ValueError, match=r"infinite bounds.*inside the wrapper.*action_bounds"):
        TrajectoryEntropyWrapper(clipped)
    with pytest.raises(ValueError, match="infinite bounds"):
        TrajectoryEntropyVectorWrapper(
            gym.wrappers.vector.ClipAction(gym.make_vec("Pendulum-v1", num_envs=2))
        )
    # The right order needs nothing: TERL inside ClipAction scores the clipped action.
    inside = gym.wrappers.ClipAction(TrajectoryEntropyWrapper(pendulum(), seed=0))
    inside.reset(seed=0)
    *_, info = inside.step(np.array([3.0], np.float32))  # PPO's sample far outside [-2, 2]
    assert np.isfinite(info["terl_log_q"])


def test_explicit_action_bounds_score_actions_within_them():
    clipped = gym.wrappers.ClipAction(pendulum())
    env = TrajectoryEntropyWrapper(clipped, action_bounds=(-2.0, 2.0), seed=0)
    assert env.config.action_bounds == (-2.0, 2.0)
    reference = TrajectoryEntropyWrapper(pendulum(), seed=0)  # the env's own [-2, 2]
    for wrapper in (env, reference):
        wrapper.reset(seed=0)
    for action in (-1.0, 0.5, 1.9):
        a = np.array([action], np.float32)
        scored = [w.step(a)[-1]["terl_log_q"] for w in (env, reference)]
        assert scored[0] == pytest.approx(scored[1])
    with pytest.raises(ValueError, match="do not fit the action shape"):
        TrajectoryEntropyWrapper(clipped, action_bounds=([-1, -1, -1], [1, 1, 1]))
    for bad, error in ((( -1.0, float("inf")), ValueError), ((1.0, -1.0), ValueError),
                       ("-1,1", TypeError), ((1.0,), ValueError)):  # fmt: skip
        with pytest.raises(error, match="action_bounds"):
            TrajectoryEntropyWrapper(pendulum(), action_bounds=bad)


def caught(build) -> list[str]:
    with warnings.catch_warnings(record=True) as found:
        warnings.simplefilter("always")
        build()
    return [str(w.message) for w in found if "TERL wraps" in str(w.message)]


def test_a_normalizer_inside_terl_is_warned_about_once_and_the_right_order_is_not():
    inner = gym.wrappers.NormalizeReward(gym.wrappers.NormalizeObservation(pendulum()))
    (message,) = caught(lambda: TrajectoryEntropyWrapper(inner))
    assert "NormalizeReward" in message and "raw_return will be normalized" in message
    assert caught(lambda: gym.wrappers.NormalizeReward(TrajectoryEntropyWrapper(pendulum()))) == []
    vector = gym.wrappers.vector.NormalizeReward(gym.make_vec("Pendulum-v1", num_envs=2))
    assert len(caught(lambda: TrajectoryEntropyVectorWrapper(vector))) == 1


def test_vecnormalize_inside_the_sb3_adapter_is_warned_about():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from terl_wrappers.integrations.sb3 import TerlVecEnvWrapper

    inside = VecNormalize(DummyVecEnv([pendulum, pendulum]))
    assert len(caught(lambda: TerlVecEnvWrapper(inside))) == 1
    outside = lambda: VecNormalize(TerlVecEnvWrapper(DummyVecEnv([pendulum])))  # noqa: E731
    assert caught(outside) == []


def test_make_terl_vec_env_gives_each_sub_environment_its_own_seed():
    pytest.importorskip("stable_baselines3")
    from terl_wrappers.integrations.sb3 import make_terl_vec_env

    first = make_terl_vec_env(pendulum, n_envs=3, seed=5, alpha=0.01)
    again = make_terl_vec_env(pendulum, n_envs=3, seed=5, alpha=0.01)
    seeds = [env.config.seed for env in first.envs]
    assert seeds == [5, 6, 7]
    weights = [next(env.model.parameters()).detach().numpy() for env in first.envs]
    assert not any(np.array_equal(weights[0], w) for w in weights[1:])  # distinct models
    for env, twin in zip(first.envs, again.envs, strict=True):  # and reproducible
        assert torch.equal(next(env.model.parameters()), next(twin.model.parameters()))
    obs = first.reset()
    assert not np.allclose(obs[0], obs[1])  # the envs themselves are seeded seed + rank
    first.step(np.zeros((3, 1), np.float32))
    with pytest.raises(ValueError, match="n_envs must be a positive int"):
        make_terl_vec_env(pendulum, n_envs=0)


def terl_walker(env_id: str, seed: int = 0):
    from terl_wrappers import make_env

    inner = make_env(env_id) if env_id.startswith("dm_control/") else gym.make(env_id)
    return TrajectoryEntropyWrapper(inner, alpha=0.01, seed=seed, bonus_before_first_update=True)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
@pytest.mark.parametrize("env_id", ["Walker2d-v5", "dm_control/walker-walk-v0"])
def test_terl_wrappers_on_real_tasks_copy_and_pickle_without_touching_the_original(env_id, how):
    import copy
    import pickle

    if how == "pickle" and env_id.startswith("dm_control/"):
        pytest.skip("make_env's FlattenObservation holds a lambda; the DMC case is deepcopy")
    original = terl_walker(env_id)
    before = [p.detach().clone() for p in original.model.parameters()]
    duplicate = (
        copy.deepcopy(original) if how == "deepcopy" else pickle.loads(pickle.dumps(original))
    )
    scores = []
    for env in (original, duplicate):
        env.reset(seed=3)
        rng = np.random.default_rng(0)
        steps = [env.step(rng.uniform(-1, 1, env.action_space.shape))[-1] for _ in range(5)]
        scores.append([info["terl_log_q"] for info in steps])
    assert scores[0] == scores[1]  # the copy scores as the original does
    for p in duplicate.model.parameters():  # changing the copy's model leaves the original's
        p.data.add_(1.0)
    assert all(torch.equal(a, b) for a, b in zip(before, original.model.parameters(), strict=True))


def test_terl_wrappers_run_inside_async_vector_env():
    envs = gym.vector.AsyncVectorEnv(
        [lambda i=i: terl_walker("Walker2d-v5", seed=i) for i in range(2)], context="spawn"
    )
    try:
        envs.reset(seed=0)
        *_, infos = envs.step(np.zeros((2, 6), np.float32))
        assert np.isfinite(infos["terl_log_q"]).all() and infos["_terl_log_q"].all()
        # Each sub-environment scored its own step in its own process (other reset seeds and
        # model seeds: other scores).
        assert infos["terl_log_q"][0] != infos["terl_log_q"][1]
    finally:
        envs.close()
