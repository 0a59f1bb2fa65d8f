from __future__ import annotations

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from terl_wrappers import TrajectoryEntropyVectorWrapper, TrajectoryEntropyWrapper
from terl_wrappers.envs.factory import register_dm_control
from terl_wrappers.online_trainer import TerlConfig
from terl_wrappers.scoring import SkipReason

LENGTHS = (5, 7, 4)  # staggered episode ends


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def vector_of_periodic(periodic_env_cls, mode: AutoresetMode) -> SyncVectorEnv:
    return SyncVectorEnv(
        [(lambda n=n: periodic_env_cls(episode_length=n)) for n in LENGTHS], autoreset_mode=mode
    )


def singles_sharing(vector: TrajectoryEntropyVectorWrapper, envs: list[gym.Env]):
    singles = []
    for env in envs:
        single = TrajectoryEntropyWrapper(env, alpha=vector.alpha, learning_starts=10**6)
        single.trainer.load_state_dict(vector.trainer.state_dict())
        single.freeze()
        singles.append(single)
    return singles


def run_side_by_side(vector, singles, steps: int, rng: np.random.Generator):
    """Step the vector wrapper and the single wrappers with the same per-env actions.

    Returns, per env, the (log q, bonus, skipped) of the vector and the single wrappers for every
    step a sub-environment really took, and the number of NEXT_STEP reset steps.
    """
    n = vector.num_envs
    mode = vector.autoreset_mode
    vector.reset(seed=0)
    for i, single in enumerate(singles):
        single.reset(seed=i)
    got = [[] for _ in range(n)]
    want = [[] for _ in range(n)]
    reset_steps = 0
    pending = np.zeros(n, dtype=bool)
    for _ in range(steps):
        actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        _, rewards, terminated, truncated, info = vector.step(actions)
        done = terminated | truncated
        for i in range(n):
            if mode == AutoresetMode.NEXT_STEP and pending[i]:
                assert info["terl_skipped"][i] == SkipReason.AUTORESET
                assert math.isnan(info["terl_log_q"][i]) and rewards[i] == 0.0
                singles[i].reset()
                reset_steps += 1
                continue
            _, reward, *_, single_info = singles[i].step(actions[i])
            got[i].append((info["terl_log_q"][i], rewards[i], info["terl_skipped"][i]))
            want[i].append((single_info["terl_log_q"], reward, single_info["terl_skipped"]))
            if done[i]:
                assert info["_terl_episode"][i]
                episode = single_info["terl_episode"]
                for key in ("raw_return", "shaped_return", "bits_per_step", "length"):
                    assert info["terl_episode"][key][i] == pytest.approx(episode[key], abs=1e-3)
                if mode == AutoresetMode.SAME_STEP:
                    singles[i].reset()
        if mode == AutoresetMode.DISABLED and done.any():
            vector.reset(options={"reset_mask": done})
            for i in np.flatnonzero(done):
                singles[i].reset()
        pending = done
    return got, want, reset_steps


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_vector_log_q_equals_single_wrappers_sharing_frozen_weights(periodic_env_cls, mode):
    vector = TrajectoryEntropyVectorWrapper(
        vector_of_periodic(periodic_env_cls, mode), alpha=0.1, seed=0
    )
    vector.freeze()
    singles = singles_sharing(vector, [periodic_env_cls(episode_length=n) for n in LENGTHS])
    got, want, reset_steps = run_side_by_side(vector, singles, 30, np.random.default_rng(0))
    for env_got, env_want in zip(got, want, strict=True):
        assert len(env_got) == len(env_want) >= 20
        for (log_q, reward, skipped), (log_q1, reward1, skipped1) in zip(
            env_got, env_want, strict=True
        ):
            assert skipped is skipped1 is None
            assert log_q == pytest.approx(log_q1, rel=1e-5, abs=1e-4)
            assert reward == pytest.approx(reward1, rel=1e-6, abs=1e-5)
    assert (reset_steps > 0) == (mode == AutoresetMode.NEXT_STEP)
    assert len(vector.trainer) == 0


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_pooled_transitions_never_cross_episodes_and_skip_reset_steps(periodic_env_cls, mode):
    vector = TrajectoryEntropyVectorWrapper(
        vector_of_periodic(periodic_env_cls, mode), alpha=0.1, seed=0, learning_starts=10**6
    )
    vector.reset(seed=0)
    rng = np.random.default_rng(1)
    steps, reset_steps = 40, 0
    for _ in range(steps):
        _, _, _, _, info = vector.step(rng.uniform(-1, 1, (3, 2)))
        reset_steps += int(sum(s == SkipReason.AUTORESET for s in info["terl_skipped"]))
    trainer, n = vector.trainer, len(vector.trainer)
    assert n == 3 * steps - reset_steps
    assert (reset_steps > 0) == (mode == AutoresetMode.NEXT_STEP)
    # Column 2 is the episode index: the final transition uses the final observation, never the
    # reset one (SAME_STEP), and no transition spans a reset step (NEXT_STEP).
    np.testing.assert_array_equal(trainer._obs[:n, 2], trainer._next_obs[:n, 2])
    # Phase 0 (cos = 1) starts an episode: there the previous action is zero.
    starts = trainer._obs[:n, 1] == 1.0
    assert starts.sum() >= 3 * 4
    np.testing.assert_array_equal(trainer._prev_action[:n][starts], 0.0)
    assert np.abs(trainer._prev_action[:n][~starts]).sum(axis=1).min() > 0


def test_disabled_autoreset_needs_a_masked_reset(periodic_env_cls):
    vector = TrajectoryEntropyVectorWrapper(
        vector_of_periodic(periodic_env_cls, AutoresetMode.DISABLED), alpha=0.1, seed=0
    )
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        vector.step(np.zeros((3, 2)))
    vector.reset(seed=0)
    for _ in range(4):
        *_, truncated, info = vector.step(np.zeros((3, 2)))
    assert truncated.tolist() == [False, False, True]
    assert info["_terl_episode"].tolist() == [False, False, True]
    assert info["terl_episode"]["length"][2] == 4
    with pytest.raises(gym.error.ResetNeeded, match=r"\[2\]"):
        vector.step(np.zeros((3, 2)))
    vector.reset(options={"reset_mask": truncated})
    *_, info = vector.step(np.zeros((3, 2)))
    assert all(s is None for s in info["terl_skipped"])


def test_non_finite_steps_are_skipped_like_the_single_wrapper(periodic_env_cls):
    kwargs = dict(nan_at=(3,), nan_reward_at=(6,))
    vector = TrajectoryEntropyVectorWrapper(
        SyncVectorEnv([lambda: periodic_env_cls(**kwargs) for _ in range(2)]), alpha=0.1, seed=0
    )
    single = TrajectoryEntropyWrapper(periodic_env_cls(**kwargs), alpha=0.1, seed=0)
    vector.reset(seed=0)
    single.reset(seed=0)
    actions = np.full((2, 2), 0.5, np.float32)
    actions[1, 0] = np.nan
    reasons = []
    for _ in range(8):
        *_, info = vector.step(actions)
        *_, single_info = single.step(actions[0])
        assert info["terl_skipped"][0] == single_info["terl_skipped"]
        assert info["terl_skipped"][1] is not None
        reasons.append(info["terl_skipped"][0])
        assert np.isfinite(info["terl_bonus"]).all()
    assert reasons[2:7] == [
        "non-finite observation after the step",
        "non-finite observation before the step",
        None,
        "non-finite reward",
        None,
    ]


def test_pooled_training_lowers_nll_with_one_round_per_train_every_vector_steps(
    periodic_env_cls, periodic_policy
):
    vector = TrajectoryEntropyVectorWrapper(
        SyncVectorEnv([lambda: periodic_env_cls(episode_length=1000) for _ in range(4)]),
        alpha=1e-3,
        seed=0,
        learning_starts=64,
        train_every=2,
        batch_size=64,
        learning_rate=3e-3,
        hidden_dim=64,
    )
    obs, _ = vector.reset(seed=0)
    early, late = [], []
    for step in range(300):
        actions = np.stack([periodic_policy(o) for o in obs])
        obs, _, _, _, info = vector.step(actions)
        (early if step < 30 else late).append(info["terl_log_q"])
    # 4 transitions per vector step; learning starts at 64 stored, then every 2 vector steps.
    assert vector.trainer.num_updates == (300 - 16) // 2 + 1
    assert np.nanmean(late[-30:]) > np.nanmean(early) + 3.0


def test_relabel_bonus_recomputes_the_collected_bonus_and_save_load_interoperate(
    tmp_path, periodic_env_cls
):
    vector = TrajectoryEntropyVectorWrapper(
        vector_of_periodic(periodic_env_cls, AutoresetMode.SAME_STEP),
        alpha=0.2,
        seed=0,
        learning_starts=8,
        train_every=1,
        batch_size=8,
        learning_rate=1e-2,
    )
    obs, _ = vector.reset(seed=0)
    rng = np.random.default_rng(2)
    prev, starts = np.zeros((3, 2), np.float32), np.ones(3, dtype=bool)
    stored = []
    for step in range(30):
        if step == 20:
            vector.freeze()
        actions = rng.uniform(-1, 1, (3, 2)).astype(np.float32)
        next_obs, _, terminated, truncated, info = vector.step(actions)
        done = terminated | truncated
        final = next_obs.copy()
        for i in np.flatnonzero(done):
            final[i] = info["final_obs"][i]
        if vector.frozen:
            stored.append((obs, actions, final, prev, starts, info["terl_bonus"]))
        obs, prev, starts = next_obs, np.where(done[:, None], 0.0, actions), done
    assert vector.trainer.num_updates > 0
    columns = [np.concatenate(c) for c in zip(*stored, strict=True)]
    bonus = vector.relabel_bonus(*columns[:4], episode_start=columns[4])
    np.testing.assert_allclose(bonus, columns[5], rtol=1e-5, atol=1e-5)

    path = vector.save(tmp_path / "shared.pt")
    single = TrajectoryEntropyWrapper(periodic_env_cls(), alpha=0.2)
    single.load(path)
    np.testing.assert_allclose(
        single.relabel_bonus(*columns[:4], episode_start=columns[4]), bonus, rtol=1e-6
    )
    vector.unfreeze()
    for _ in range(20):
        vector.step(rng.uniform(-1, 1, (3, 2)))
    assert not np.allclose(vector.relabel_bonus(*columns[:4], episode_start=columns[4]), bonus)


def test_dmc_dict_observations_in_a_vector_env_match_single_wrappers():
    # Shimmy's DMC envs return Dict observations; the vector wrapper flattens them batched.
    register_dm_control()
    vector = TrajectoryEntropyVectorWrapper(
        gym.make_vec("dm_control/cheetah-run-v0", num_envs=2, vectorization_mode="sync"),
        alpha=1e-3,
        seed=0,
    )
    vector.freeze()
    assert isinstance(vector.single_observation_space, spaces.Dict)
    singles = singles_sharing(vector, [gym.make("dm_control/cheetah-run-v0") for _ in range(2)])
    vector.reset(seed=0)
    for i, single in enumerate(singles):
        single.reset(seed=i)
    rng = np.random.default_rng(0)
    for _ in range(5):
        actions = rng.uniform(-1, 1, (2, 6))
        _, _, _, _, info = vector.step(actions)
        for i, single in enumerate(singles):
            *_, single_info = single.step(actions[i])
            assert info["terl_log_q"][i] == pytest.approx(single_info["terl_log_q"], abs=1e-3)


def test_argument_checks(periodic_env_cls):
    envs = SyncVectorEnv([periodic_env_cls])
    with pytest.raises(ValueError, match="train_every"):
        TrajectoryEntropyVectorWrapper(envs, train_every=0)
    with pytest.raises(ValueError, match="alpha"):
        TrajectoryEntropyVectorWrapper(envs, alpha=-1.0)
    wrapper = TrajectoryEntropyVectorWrapper(envs, alpha=0.1)
    with pytest.raises(ValueError, match="alpha"):
        wrapper.alpha = math.nan
    with pytest.raises(TypeError, match="Box action space"):
        TrajectoryEntropyVectorWrapper(gym.make_vec("CartPole-v1", num_envs=2))
    with pytest.raises(ValueError, match="shape"):
        wrapper.relabel_bonus(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(4))


def test_vector_copies_score_with_their_own_weights_and_alpha_follows_target_bits(
    periodic_env_cls,
):
    import copy

    envs = TrajectoryEntropyVectorWrapper(
        vector_of_periodic(periodic_env_cls, AutoresetMode.NEXT_STEP),
        alpha=1e-2,
        target_bits=-20.0,  # out of reach for random actions: alpha must grow
        alpha_lr=0.05,
        seed=0,
        learning_starts=16,
        train_every=1,
        batch_size=16,
    )
    rng = np.random.default_rng(0)
    envs.reset(seed=0)
    for _ in range(20):
        envs.step(rng.uniform(-1, 1, (3, 2)).astype(np.float32))
    clone = copy.deepcopy(envs)
    clone.reset(seed=1)
    for _ in range(80):
        _, _, _, _, info = clone.step(rng.uniform(-1, 1, (3, 2)).astype(np.float32))
    assert clone.alpha > 1e-2 and clone.alpha > envs.alpha
    assert np.allclose(info["terl_alpha"], clone.alpha, rtol=0.05)
    # The clone's batched NumPy scores equal its own torch model's.
    z = clone.trainer.model.encode(torch.zeros(1, 3)).detach().numpy()[0]
    z_numpy = clone.trainer.numpy_model.encode(np.zeros(3, np.float32))
    np.testing.assert_allclose(z_numpy, z, atol=1e-5)


def test_vector_huge_observations_are_skipped_and_actions_are_shape_checked(periodic_env_cls):
    envs = TrajectoryEntropyVectorWrapper(
        SyncVectorEnv([lambda: periodic_env_cls(episode_length=1000)] * 2),
        alpha=0.1,
        seed=0,
        learning_starts=8,
        train_every=1,
        batch_size=8,
    )
    envs.reset(seed=0)
    scorer = envs._scorer
    for step in range(60):
        actions = np.zeros((2, 2), np.float32)
        if 20 <= step < 30:  # what the inner envs returned last is absurdly large (finite)
            scorer._flat_obs[0] *= np.float32(1e30)
            scorer._z_ok[0] = False
        _, rewards, _, _, info = envs.step(actions)
        assert np.isfinite(rewards).all()
        assert all(torch.isfinite(p).all() for p in envs.model.parameters())
        if 20 <= step < 30:
            assert "log q" in info["terl_skipped"][0] and info["terl_skipped"][1] is None
    with pytest.raises(ValueError, match="shape"):
        envs.step(np.zeros((2, 1), np.float32))


def test_the_vector_wrapper_records_its_constructor_arguments(periodic_env_cls):
    envs = TrajectoryEntropyVectorWrapper(
        SyncVectorEnv([periodic_env_cls] * 2), alpha=0.1, target_bits=-3.0, batch_size=16, seed=4
    )
    kwargs = envs._saved_kwargs
    assert (kwargs["alpha"], kwargs["target_bits"], kwargs["batch_size"], kwargs["seed"]) == (
        0.1,
        -3.0,
        16,
        4,
    )
    assert isinstance(envs, gym.utils.RecordConstructorArgs)
    rebuilt = TrajectoryEntropyVectorWrapper(SyncVectorEnv([periodic_env_cls] * 2), **kwargs)
    assert rebuilt.config == envs.config
    assert all(
        torch.equal(a, b)
        for a, b in zip(envs.model.parameters(), rebuilt.model.parameters(), strict=True)
    )


def test_the_vector_wrapper_takes_a_config_and_counts_train_every_in_vector_steps(
    periodic_env_cls,
):
    config = TerlConfig(alpha=0.1, train_every=2, hidden_dim=32)
    envs = TrajectoryEntropyVectorWrapper(SyncVectorEnv([periodic_env_cls] * 3), config, seed=1)
    assert envs.config == replace(config, seed=1)
    assert envs.trainer.training.train_every == 6 and envs.model.config.hidden_dim == 32
    with pytest.raises(TypeError, match="unknown TERL setting 'batchsize'"):
        TrajectoryEntropyVectorWrapper(SyncVectorEnv([periodic_env_cls]), batchsize=16)
