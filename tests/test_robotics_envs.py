"""Goal-conditioned Dict observations: gymnasium-robotics' FetchReach under the TERL wrappers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

pytest.importorskip(
    "gymnasium_robotics",
    reason='the "robotics" extra is not installed: pip install -e ".[robotics]" '
    "(the README's install command includes it)",
)

import gymnasium_robotics

from terl_wrappers import TrajectoryEntropyVectorWrapper, TrajectoryEntropyWrapper

gym.register_envs(gymnasium_robotics)

ENV_ID = "FetchReach-v4"


def model_log_q(wrapper, obs, action, next_obs, prev_action, keys) -> float:
    flat = [np.concatenate([o[k] for k in keys]).astype(np.float32) for o in (obs, next_obs)]
    tensors = (
        torch.as_tensor(np.asarray(x, np.float32))[None]
        for x in (flat[0], action, flat[1], prev_action)
    )
    with torch.no_grad():
        return wrapper.model.log_prob(*tensors).item()


@pytest.mark.parametrize(
    "keys",
    [None, ("observation", "desired_goal")],
    ids=["all-keys", "observation+desired_goal"],
)
def test_fetch_reach_dict_observations_are_flattened_by_the_chosen_keys(keys):
    env = TrajectoryEntropyWrapper(
        gym.make(ENV_ID), alpha=0.01, observation_keys=keys, seed=0, bonus_before_first_update=True
    )
    # Gymnasium's Dict space sorts its keys, and the encoder reads them in that order.
    order = sorted(keys or env.observation_space.spaces)
    assert env.model.config.obs_dim == sum(env.observation_space[k].shape[0] for k in order)
    obs, _ = env.reset(seed=0)
    prev = np.zeros(4, np.float32)
    for _ in range(5):
        action = env.action_space.sample()
        next_obs, reward, _, _, info = env.step(action)
        assert type(reward) is float and info["terl_skipped"] is None
        assert info["terl_log_q"] == pytest.approx(
            model_log_q(env, obs, action, next_obs, prev, order), abs=1e-4
        )
        assert reward == pytest.approx(info["terl_raw_reward"] + 0.01 * info["terl_log_q"])
        assert "is_success" in info  # the inner env's info is kept
        obs, prev = next_obs, action


def test_frozen_wrapper_on_fetch_reach_passes_gymnasiums_env_checker():
    env = TrajectoryEntropyWrapper(gym.make(ENV_ID), alpha=0.01, seed=0)
    env.freeze()
    check_env(env, skip_render_check=True)


def test_vector_wrapper_on_fetch_reach_matches_single_wrappers_over_an_episode_end():
    vector = TrajectoryEntropyVectorWrapper(
        gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync"),
        alpha=0.01,
        observation_keys=("observation", "desired_goal"),
        seed=0,
    )
    vector.freeze()
    singles = []
    for _ in range(2):
        single = TrajectoryEntropyWrapper(
            gym.make(ENV_ID), alpha=0.01, observation_keys=("observation", "desired_goal")
        )
        single.trainer.load_state_dict(vector.trainer.state_dict())
        single.freeze()
        singles.append(single)
    vector.reset(seed=0)
    for i, single in enumerate(singles):
        single.reset(seed=i)
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(52):  # FetchReach truncates at 50; step 51 is NEXT_STEP's reset step
        actions = rng.uniform(-1, 1, (2, 4)).astype(np.float32)
        _, rewards, _, truncated, info = vector.step(actions)
        for i, single in enumerate(singles):
            if info["terl_skipped"][i] is not None:
                assert np.isnan(info["terl_log_q"][i])
                single.reset()  # unseeded, as the autoreset: the RNG continues
                continue
            _, reward, _, single_truncated, single_info = single.step(actions[i])
            assert info["terl_log_q"][i] == pytest.approx(single_info["terl_log_q"], abs=1e-3)
            assert rewards[i] == pytest.approx(reward, abs=1e-4)
            assert truncated[i] == single_truncated
        episodes += int(truncated.sum())
    assert episodes == 2
