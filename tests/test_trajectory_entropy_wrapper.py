from __future__ import annotations

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from terl_wrappers import TrajectoryEntropyWrapper, make_env
from terl_wrappers.dual_ascent import ALPHA_BOUNDS, TARGET_BITS_LIMIT
from terl_wrappers.online_trainer import TerlConfig
from terl_wrappers.spaces import ActionNormalizer


def torch_log_q(wrapper, obs, action, next_obs, prev_action) -> float:
    with torch.no_grad():
        tensors = (
            torch.as_tensor(np.asarray(x, np.float32))[None]
            for x in (obs, action, next_obs, prev_action)
        )
        return wrapper.model.log_prob(*tensors).item()


def test_shaped_reward_is_raw_plus_alpha_log_q_and_log_q_is_the_models(periodic_env_cls):
    env = TrajectoryEntropyWrapper(
        periodic_env_cls(), alpha=0.3, seed=0, learning_starts=10**6, bonus_before_first_update=True
    )
    obs, _ = env.reset(seed=0)
    prev = np.zeros(2, np.float32)
    for _ in range(20):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, info = env.step(action)
        assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
        assert reward == info["terl_raw_reward"] + 0.3 * info["terl_log_q"]
        assert info["terl_bonus"] == 0.3 * info["terl_log_q"]
        assert info["terl_bits"] == pytest.approx(-info["terl_log_q"] / math.log(2))
        assert info["terl_skipped"] is None
        assert info["terl_log_q"] == pytest.approx(
            torch_log_q(env, obs, action, next_obs, prev), abs=1e-4
        )
        obs, prev = next_obs, action


def test_no_bonus_is_paid_before_the_models_first_update(periodic_env_cls):
    env = TrajectoryEntropyWrapper(
        periodic_env_cls(), alpha=0.3, seed=0, learning_starts=64, batch_size=32, train_every=8
    )
    env.reset(seed=0)
    seen = []
    for _ in range(200):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
        if info["terl_skipped"] is None:
            seen.append((env.trainer.num_updates, info["terl_bonus_on"], reward, info))
    before = [(r, i) for updates, on, r, i in seen if not on]
    after = [(r, i) for updates, on, r, i in seen if on]
    assert len(before) >= 64 and after, "the model must update within the episode"
    for reward, info in before:
        # log q is still measured, but the agent gets the raw reward.
        assert reward == info["terl_raw_reward"] and info["terl_bonus"] == 0.0
        assert math.isfinite(info["terl_log_q"])
    for reward, info in after:
        assert reward == info["terl_raw_reward"] + 0.3 * info["terl_log_q"]
    # The step whose transition triggered the first update was scored by the untrained model.
    first_on = next(i for i, (_, on, _, _) in enumerate(seen) if on)
    assert seen[first_on - 1][0] == 1 and seen[first_on][0] == 1
    # Relabeling follows the same rule: nothing before the first update.
    fresh = TrajectoryEntropyWrapper(periodic_env_cls(), alpha=0.3, seed=0)
    obs, _ = fresh.reset(seed=0)
    action = fresh.action_space.sample()
    next_obs, *_ = fresh.step(action)
    batch = (obs[None], action[None], next_obs[None], np.zeros((1, 2)))
    assert fresh.relabel_bonus(*batch).tolist() == [0.0]
    with pytest.raises(TypeError, match="bonus_before_first_update must be True or False"):
        TrajectoryEntropyWrapper(periodic_env_cls(), bonus_before_first_update="yes")


def test_alpha_zero_leaves_rewards_unchanged_on_dmc():
    bare = make_env("dm_control/walker-walk-v0", record_statistics=False)
    wrapped = TrajectoryEntropyWrapper(
        make_env("dm_control/walker-walk-v0", record_statistics=False), alpha=0.0, seed=0
    )
    bare.reset(seed=3)
    wrapped.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(30):
        action = rng.uniform(-1, 1, size=6)
        _, r_bare, *_ = bare.step(action)
        _, r_wrapped, _, _, info = wrapped.step(action)
        assert r_wrapped == r_bare == info["terl_raw_reward"]
        assert math.isfinite(info["terl_log_q"])


def heldout_nll(wrapper, transitions) -> float:
    columns = zip(*transitions, strict=True)
    obs, action, next_obs, prev = (torch.as_tensor(np.stack(c)) for c in columns)
    with torch.no_grad():
        return wrapper.model.loss(obs, action, next_obs, prev).item()


def test_online_training_lowers_nll_on_a_periodic_environment(periodic_env_cls, periodic_policy):
    env = TrajectoryEntropyWrapper(
        periodic_env_cls(),
        alpha=1e-3,
        seed=0,
        learning_starts=64,
        train_every=1,
        batch_size=64,
        learning_rate=1e-3,
    )
    # Held-out transitions of the same predictable policy.
    heldout, probe = [], periodic_env_cls()
    obs, _ = probe.reset()
    prev = np.zeros(2, np.float32)
    for _ in range(100):
        action = periodic_policy(obs)
        next_obs, *_ = probe.step(action)
        heldout.append((obs, action, next_obs, prev))
        obs, prev = next_obs, action

    before = heldout_nll(env, heldout)
    obs, _ = env.reset(seed=0)
    bonuses = []
    for _ in range(1500):
        obs, _, terminated, truncated, info = env.step(periodic_policy(obs))
        bonuses.append(info["terl_log_q"])
        if terminated or truncated:
            obs, _ = env.reset()
    after = heldout_nll(env, heldout)
    assert env.trainer.num_updates == 1500 - 64 + 1
    assert after < before - 3.0, (before, after)
    assert np.mean(bonuses[-100:]) > np.mean(bonuses[:100]) + 3.0


def test_episode_boundaries_reset_the_previous_action_and_split_transitions(periodic_env_cls):
    env = TrajectoryEntropyWrapper(
        periodic_env_cls(episode_length=7), alpha=0.1, seed=0, learning_starts=10**6
    )
    rng = np.random.default_rng(1)
    first_step_checked = 0
    for episode in range(3):
        obs, _ = env.reset(seed=episode)
        for t in range(7):
            action = rng.uniform(-1, 1, 2).astype(np.float32)
            next_obs, _, _, truncated, info = env.step(action)
            if t == 0:
                expected = torch_log_q(env, obs, action, next_obs, np.zeros(2))
                assert info["terl_log_q"] == pytest.approx(expected, abs=1e-4)
                first_step_checked += 1
            obs = next_obs
        assert truncated and info["terl_episode"]["length"] == 7

    trainer = env.trainer
    n = len(trainer)
    assert n == 21
    # Column 2 of the observation is the episode index: no stored transition crosses episodes.
    np.testing.assert_array_equal(trainer._obs[:n, 2], trainer._next_obs[:n, 2])
    starts = np.flatnonzero(np.diff(trainer._obs[:n, 2], prepend=-1))
    assert list(starts) == [0, 7, 14]
    np.testing.assert_array_equal(trainer._prev_action[starts], 0.0)
    np.testing.assert_array_equal(trainer._prev_action[1:7], trainer._action[0:6])
    assert first_step_checked == 3


def test_episode_info_sums_raw_and_shaped_rewards(periodic_env_cls):
    env = TrajectoryEntropyWrapper(periodic_env_cls(episode_length=5), alpha=0.5, seed=0)
    env.reset(seed=0)
    raw = shaped = 0.0
    for _ in range(5):
        _, reward, _, _, info = env.step(env.action_space.sample())
        raw += info["terl_raw_reward"]
        shaped += reward
    assert info["terl_episode"]["raw_return"] == pytest.approx(raw)
    assert info["terl_episode"]["shaped_return"] == pytest.approx(shaped)


def test_save_load_round_trip_gives_identical_log_q(tmp_path, periodic_env_cls, periodic_policy):
    kwargs = dict(alpha=0.1, learning_starts=32, train_every=1, batch_size=32)
    env = TrajectoryEntropyWrapper(periodic_env_cls(episode_length=200), seed=0, **kwargs)
    obs, _ = env.reset(seed=0)
    for _ in range(100):
        obs, *_ = env.step(periodic_policy(obs))
    path = env.save(tmp_path / "sub" / "model.pt")
    assert path.is_file() and not list(path.parent.glob("*.tmp"))

    other = TrajectoryEntropyWrapper(periodic_env_cls(episode_length=200), seed=123, **kwargs)
    other.load(path)
    assert other.trainer.num_updates == env.trainer.num_updates
    for s, t in zip(
        env.trainer.optimizer.state_dict()["state"].values(),
        other.trainer.optimizer.state_dict()["state"].values(),
        strict=True,
    ):
        torch.testing.assert_close(s["exp_avg"], t["exp_avg"])
    env.freeze()
    other.freeze()
    env.unwrapped.episode = other.unwrapped.episode = -1  # same inner state for both
    o1, _ = env.reset(seed=5)
    other.reset(seed=5)
    for _ in range(20):
        action = periodic_policy(o1)
        o1, _, _, _, i1 = env.step(action)
        _, _, _, _, i2 = other.step(action)
        assert i1["terl_log_q"] == i2["terl_log_q"]


def test_load_rejects_missing_foreign_and_mismatched_files(tmp_path, periodic_env_cls):
    env = TrajectoryEntropyWrapper(periodic_env_cls(), alpha=0.1, seed=0)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        env.load(tmp_path / "missing.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not a terl-wrappers entropy-model checkpoint"):
        env.load(tmp_path / "foreign.pt")
    other = TrajectoryEntropyWrapper(periodic_env_cls(action_dim=3), alpha=0.1, seed=0)
    other.save(tmp_path / "three_dim.pt")
    with pytest.raises(ValueError, match=r"other spaces.*action_dim: saved 3 vs here 2"):
        env.load(tmp_path / "three_dim.pt")


def test_rejects_bad_arguments_and_spaces(periodic_env_cls):
    with pytest.raises(TypeError, match="Box action space"):
        TrajectoryEntropyWrapper(gym.make("CartPole-v1"))
    for bad in (-1e-3, math.nan, math.inf):
        with pytest.raises(ValueError, match="alpha must be finite and >= 0"):
            TrajectoryEntropyWrapper(periodic_env_cls(), alpha=bad)
    with pytest.raises(TypeError, match="alpha must be a real number"):
        TrajectoryEntropyWrapper(periodic_env_cls(), alpha="0.1")
    with pytest.raises(ValueError, match="batch_size"):
        TrajectoryEntropyWrapper(periodic_env_cls(), batch_size=0)
    env = periodic_env_cls()
    env.observation_space = spaces.Sequence(spaces.Box(-1, 1, (2,)))
    with pytest.raises(TypeError, match="cannot be flattened"):
        TrajectoryEntropyWrapper(env)
    wrapper = TrajectoryEntropyWrapper(periodic_env_cls())
    with pytest.raises(ValueError, match="alpha"):
        wrapper.alpha = -1.0
    with pytest.raises(gym.error.ResetNeeded):
        wrapper.step(np.zeros(2, np.float32))


def test_settings_come_from_one_config_and_unknown_names_are_refused(periodic_env_cls):
    config = TerlConfig(alpha=0.1, batch_size=16, hidden_dim=32)
    env = TrajectoryEntropyWrapper(periodic_env_cls(), config, seed=3, learning_starts=8)
    assert env.config == replace(config, seed=3, learning_starts=8) and config.seed is None
    assert env.model.config.hidden_dim == 32 and env.trainer.training.batch_size == 16
    # What RecordConstructorArgs recorded rebuilds the wrapper: same settings, same weights.
    rebuilt = TrajectoryEntropyWrapper(periodic_env_cls(), **env._saved_kwargs)
    assert rebuilt.config == env.config
    assert all(
        torch.equal(a, b)
        for a, b in zip(env.model.parameters(), rebuilt.model.parameters(), strict=True)
    )
    with pytest.raises(TypeError, match=r"unknown TERL setting 'learning_start'.*learning_starts"):
        TrajectoryEntropyWrapper(periodic_env_cls(), learning_start=10)
    with pytest.raises(TypeError, match="config must be a TerlConfig"):
        TrajectoryEntropyWrapper(periodic_env_cls(), 0.1)


def test_gym_make_rebuilds_the_wrapper_from_its_spec():
    env = TrajectoryEntropyWrapper(gym.make("Pendulum-v1"), alpha=0.01, hidden_dim=32, seed=2)
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, TrajectoryEntropyWrapper) and rebuilt.config == env.config


#: A CUDA device this machine lacks: past its count, or any where it has none.
MISSING_CUDA_DEVICE = f"cuda:{torch.cuda.device_count()}" if torch.cuda.is_available() else "cuda"


@pytest.mark.parametrize(
    ("settings", "error", "match"),
    [
        ({"seed": -1}, ValueError, "seed"),
        ({"batch_size": True}, ValueError, "batch_size"),
        ({"learning_starts": -1}, ValueError, "learning_starts"),
        ({"target_bits": math.inf}, ValueError, "target_bits"),
        ({"alpha_lr": 0.0}, ValueError, "alpha_lr"),
        ({"hidden_dim": 0}, ValueError, "hidden_dim"),
        ({"log_std_bounds": (2.0, -5.0)}, ValueError, "log_std_min"),
        ({"log_std_bounds": (-5.0,)}, ValueError, "log_std_bounds"),
        ({"observation_keys": "velocity"}, TypeError, "observation_keys"),
        # Issue 25: each names its field and says what it takes.
        ({"hidden_dim": True}, ValueError, "hidden_dim must be a positive integer.*not a bool"),
        ({"latent_dim": 16.0}, ValueError, "latent_dim must be a positive integer"),
        ({"learning_rate": "1e-3"}, TypeError, "learning_rate must be a real number.*str"),
        ({"learning_rate": True}, TypeError, "learning_rate must be a real number.*bool"),
        ({"alpha_lr": math.nan}, ValueError, "alpha_lr must be finite"),
        ({"target_bits": "2"}, TypeError, "target_bits must be a real number"),
        ({"log_std_bounds": ("-5", 2.0)}, TypeError, "log_std_bounds must be a real number"),
        ({"seed": 2**70}, ValueError, r"seed must be .* \[0, 2\*\*64 - 1\]"),
        ({"seed": 2**64}, ValueError, "seed"),
        ({"seed": 3.0}, ValueError, "seed"),
        ({"device": "gpu"}, ValueError, "device must be a torch device"),
        ({"device": MISSING_CUDA_DEVICE}, ValueError, "device='cuda.*CUDA"),
        ({"alpha": 5, "target_bits": 1.0}, ValueError, "starting alpha must be in .1e-08, 1."),
        ({"alpha": 1e-9, "target_bits": 1.0}, ValueError, "starting alpha must be in"),
        ({"target_bits": math.nan}, ValueError, "target_bits must be None or a finite"),
        ({"target_bits": 1e39}, ValueError, r"\|target_bits\| <= 1e\+06"),
        ({"target_bits": -1.0000001e6}, ValueError, "TARGET_BITS_LIMIT"),
    ],
)
def test_the_config_checks_each_setting_when_made(settings, error, match):
    with pytest.raises(error, match=match):
        TerlConfig(**settings)


def test_the_config_keeps_the_edges_of_each_range():
    config = TerlConfig(seed=2**64 - 1, target_bits=-TARGET_BITS_LIMIT, alpha=ALPHA_BOUNDS[0])
    assert (config.seed, config.target_bits) == (2**64 - 1, -1e6)
    assert TerlConfig(target_bits=TARGET_BITS_LIMIT, alpha=ALPHA_BOUNDS[1]).alpha == 1.0
    # torch takes the largest seed: the wrapper builds and seeds its model with it.
    TrajectoryEntropyWrapper(gym.make("Pendulum-v1"), config, hidden_dim=8)


def test_numpy_settings_become_plain_values_and_their_model_file_loads(tmp_path, periodic_env_cls):
    settings = dict(
        alpha=np.float32(0.01),
        target_bits=np.float64(-3),
        latent_dim=np.int64(16),
        hidden_dim=np.int32(32),
        learning_rate=np.float64(1e-3),
        batch_size=np.int64(16),
        learning_starts=np.int64(16),
        train_every=np.int64(1),
        log_std_bounds=np.array([-4.0, 1.0]),
        seed=np.int64(0),
    )
    config = TerlConfig(**settings)
    for name, value in settings.items():
        kept = getattr(config, name)
        assert type(kept) is (tuple if name == "log_std_bounds" else type(value.item())), name
        assert kept == (tuple(value.tolist()) if name == "log_std_bounds" else value), name
    env = TrajectoryEntropyWrapper(periodic_env_cls(), config)
    _run(env, 40)
    assert env.trainer.num_updates > 0
    path = env.save(tmp_path / "model.pt")
    other = TrajectoryEntropyWrapper(periodic_env_cls(), config)
    other.load(path)  # torch.load(weights_only=True): only plain values and tensors
    assert other.alpha == env.alpha and other.trainer.num_updates == env.trainer.num_updates


def test_the_config_normalizes_device_keys_and_bounds():
    config = TerlConfig(device=torch.device("cpu"), observation_keys=["a"], log_std_bounds=[-4, 1])
    assert (config.device, config.observation_keys, config.log_std_bounds) == (
        "cpu",
        ("a",),
        (-4.0, 1.0),
    )


def test_non_finite_observations_and_rewards_never_reach_the_weights(periodic_env_cls):
    inner = periodic_env_cls(nan_at=tuple(range(10, 200, 17)), nan_reward_at=(40, 41))
    env = TrajectoryEntropyWrapper(
        inner, alpha=0.1, seed=0, learning_starts=16, train_every=1, batch_size=16
    )
    env.reset(seed=0)
    reasons = set()
    for _ in range(200):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        if info["terl_skipped"] is not None:
            reasons.add(info["terl_skipped"])
            assert info["terl_bonus"] == 0.0 and math.isnan(info["terl_log_q"])
        else:
            assert math.isfinite(reward)
        if terminated or truncated:
            env.reset()
    assert reasons == {
        "non-finite observation before the step",
        "non-finite observation after the step",
        "non-finite reward",
    }
    n = len(env.trainer)
    assert np.isfinite(env.trainer._obs[:n]).all() and np.isfinite(env.trainer._next_obs[:n]).all()
    assert env.trainer.num_updates > 100
    assert all(torch.isfinite(p).all() for p in env.model.parameters())


def test_asymmetric_action_bounds_are_normalized_from_the_space():
    env = make_env("dm_control/quadruped-walk-v0")
    normalize = ActionNormalizer(env.action_space)
    np.testing.assert_allclose(normalize(env.action_space.low), -1.0)
    np.testing.assert_allclose(normalize(env.action_space.high), 1.0)
    middle = (env.action_space.low + env.action_space.high) / 2
    np.testing.assert_allclose(normalize(middle), 0.0, atol=1e-6)
    np.testing.assert_allclose(normalize(env.action_space.high * 10), 1.0)


def test_the_per_step_normalization_and_finite_check_match_numpy_bit_for_bit():
    from terl_wrappers.scoring import all_finite

    rng = np.random.default_rng(0)
    unit = ActionNormalizer(spaces.Box(-1, 1, (6,), np.float64))  # DMC's bounds: no rescaling
    wide = ActionNormalizer(spaces.Box(np.array([0.0, -2, -1]), np.array([1.0, 2, 1]), (3,), float))
    for i in range(500):
        for normalize, dim in ((unit, 6), (wide, 3)):
            action = rng.uniform(-3, 3, dim)
            if i % 5 == 0:
                action[i % dim] = (np.nan, np.inf, -np.inf, -0.0, 1e30)[i // 5 % 5]
            copy = action.copy()
            got = normalize(action)
            scaled = (action.astype(np.float32) - normalize._center) * normalize._inv_half_range
            assert got.tobytes() == np.clip(scaled, -1.0, 1.0).tobytes()
            assert got is not action and np.array_equal(action, copy, equal_nan=True)
            assert all_finite(got) == bool(np.isfinite(got).all())
    tricky = [np.zeros(0, np.float32), np.full(3, 3e38, np.float32), np.array([1e308, 1e308])]
    tricky += [np.array([1.0, np.inf]), np.ones((2, 2)), np.full(300, np.nan, np.float32)]
    for x in tricky:
        assert all_finite(x) == bool(np.isfinite(x).all())


def test_dict_observations_are_flattened_for_the_encoder():
    import shimmy

    gym.register_envs(shimmy)
    env = TrajectoryEntropyWrapper(gym.make("dm_control/cheetah-run-v0"), alpha=1e-3, seed=0)
    assert isinstance(env.observation_space, spaces.Dict)
    assert env.model.config.obs_dim == 17
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert math.isfinite(reward) and math.isfinite(info["terl_log_q"])
    keyed = TrajectoryEntropyWrapper(
        gym.make("dm_control/cheetah-run-v0"), observation_keys=("velocity",), seed=0
    )
    assert keyed.model.config.obs_dim == 9


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "dm_control/cheetah-run-v0"])
def test_frozen_seeded_wrapper_passes_gymnasium_env_checker(env_id):
    env = make_env(env_id, terl_alpha=0.01, terl_kwargs={"seed": 0})
    env.freeze()
    with pytest.warns(UserWarning):  # the checker warns that a wrapper is applied; that is all
        check_env(env, skip_render_check=True)


def test_unfrozen_wrapper_changes_its_weights_but_frozen_does_not(periodic_env_cls):
    env = TrajectoryEntropyWrapper(
        periodic_env_cls(episode_length=100), seed=0, learning_starts=8, train_every=1, batch_size=8
    )
    env.reset(seed=0)
    env.freeze()
    for _ in range(30):
        env.step(env.action_space.sample())
    assert env.frozen and len(env.trainer) == 0 and env.trainer.num_updates == 0
    env.unfreeze()
    for _ in range(30):
        env.step(env.action_space.sample())
    assert env.trainer.num_updates == 30 - 8 + 1


# ------------------------------------------------------- copies, bad input, episode ends
def _run(env, steps, seed=0):
    """Random actions for ``steps`` steps, resetting at episode ends; the last info."""
    env.reset(seed=seed)
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return info


@pytest.mark.parametrize("copy_kind", ["deepcopy", "pickle"])
def test_a_copied_wrapper_scores_with_its_own_current_weights(copy_kind, periodic_env_cls):
    import copy
    import pickle

    env = TrajectoryEntropyWrapper(
        periodic_env_cls(), alpha=0.1, seed=0, learning_starts=32, train_every=1, batch_size=32
    )
    _run(env, 40)
    clone = copy.deepcopy(env) if copy_kind == "deepcopy" else pickle.loads(pickle.dumps(env))
    before = [p.detach().clone() for p in env.model.parameters()]
    _run(clone, 200, seed=1)
    assert clone.trainer.num_updates > env.trainer.num_updates
    # The clone's per-step scores come from its own trained weights, not a snapshot of them.
    clone.freeze()
    obs, _ = clone.reset(seed=2)
    action = clone.action_space.sample()
    next_obs, _, _, _, info = clone.step(action)
    expected = torch_log_q(clone, obs, action, next_obs, np.zeros(2, np.float32))
    assert info["terl_log_q"] == pytest.approx(expected, abs=1e-4)
    # and the original's weights were not touched by the clone's training
    assert all(torch.equal(a, b) for a, b in zip(before, env.model.parameters(), strict=True))


def test_huge_observations_are_skipped_and_never_poison_the_model(periodic_env_cls):
    class Huge(gym.ObservationWrapper):
        """Observations of absurd but finite size for steps 100-139."""

        def __init__(self, env):
            super().__init__(env)
            self.calls = 0

        def observation(self, obs):
            self.calls += 1
            return obs * np.float32(1e30) if 100 <= self.calls < 140 else obs

    env = TrajectoryEntropyWrapper(
        Huge(periodic_env_cls(episode_length=1000)),
        alpha=0.1,
        seed=0,
        learning_starts=16,
        train_every=1,
        batch_size=16,
    )
    env.reset(seed=0)
    skipped, rewards = [], []
    for _ in range(300):
        _, reward, _, _, info = env.step(env.action_space.sample())
        rewards.append(reward)
        skipped.append(info["terl_skipped"])
        assert all(torch.isfinite(p).all() for p in env.model.parameters())
    assert all(math.isfinite(r) for r in rewards)
    assert any(reason is not None and "log q" in reason for reason in skipped[98:141])
    assert all(reason is None for reason in skipped[150:])  # normal again, scored again
    assert env.trainer.num_updates > 200


def test_stepping_after_the_episode_ended_needs_a_reset(periodic_env_cls):
    env = TrajectoryEntropyWrapper(periodic_env_cls(episode_length=3), alpha=0.1, seed=0)
    with pytest.raises(gym.error.ResetNeeded, match="before step"):
        env.step(env.action_space.sample())
    env.reset(seed=0)
    for _ in range(3):
        *_, info = env.step(env.action_space.sample())
    assert "terl_episode" in info
    with pytest.raises(gym.error.ResetNeeded, match="episode ended"):
        env.step(env.action_space.sample())
    env.reset()
    *_, info = env.step(env.action_space.sample())
    assert info["terl_skipped"] is None and "terl_episode" not in info


@pytest.mark.parametrize(("env_id", "shape"), [("Pendulum-v1", (2,)), ("Pendulum-v1", ())])
def test_an_action_of_the_wrong_shape_is_refused_before_the_env_steps(env_id, shape):
    env = TrajectoryEntropyWrapper(gym.make(env_id), alpha=0.1, seed=0)
    env.reset(seed=0)
    state = env.unwrapped.state.copy()
    with pytest.raises(ValueError, match=r"action of shape .* action space of shape \(1,\)"):
        env.step(np.zeros(shape, np.float32))
    np.testing.assert_array_equal(env.unwrapped.state, state)  # the inner env did not step


def test_a_one_element_action_is_not_broadcast_onto_a_wider_box(periodic_env_cls):
    env = TrajectoryEntropyWrapper(periodic_env_cls(action_dim=2), alpha=0.1, seed=0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(1, np.float32))


# ------------------------------------------------------------------- automatic alpha
def test_target_bits_moves_alpha_towards_the_budget_and_reports_it(periodic_env_cls):
    def make(target):
        return TrajectoryEntropyWrapper(
            periodic_env_cls(episode_length=1000),
            alpha=1e-2,
            target_bits=target,
            alpha_lr=0.05,
            seed=0,
            learning_starts=32,
            train_every=1,
            batch_size=32,
        )

    # Random actions on [-1, 1]^2 cost about 2 bits per step at best: a target far below that
    # is out of reach, so alpha must grow; one far above is met at once, so alpha must shrink.
    strict, loose = make(-20.0), make(20.0)
    info_strict, info_loose = _run(strict, 300), _run(loose, 300)
    assert strict.alpha > 1e-2 > loose.alpha
    # The last step's alpha is the one before the last update: one Adam step of log alpha
    # (about alpha_lr) away, exp(0.05) = 1.051.
    assert info_strict["terl_alpha"] == pytest.approx(strict.alpha, rel=0.06)
    assert info_loose["terl_alpha"] == pytest.approx(loose.alpha, rel=0.06)
    with pytest.raises(ValueError, match="positive starting alpha"):
        TrajectoryEntropyWrapper(periodic_env_cls(), alpha=0.0, target_bits=0.0)


def test_a_learned_alpha_is_saved_and_loaded(tmp_path, periodic_env_cls):
    kwargs = dict(alpha=1e-2, target_bits=-20.0, alpha_lr=0.05, learning_starts=32)
    env = TrajectoryEntropyWrapper(periodic_env_cls(), seed=0, train_every=1, **kwargs)
    _run(env, 200)
    path = env.save(tmp_path / "model.pt")
    other = TrajectoryEntropyWrapper(periodic_env_cls(), seed=1, **kwargs)
    other.load(path)
    assert other.alpha == env.alpha != 1e-2
    fixed = TrajectoryEntropyWrapper(periodic_env_cls(), alpha=1e-2, seed=1)
    with pytest.raises(ValueError, match="target_bits"):
        fixed.load(path)


def test_alpha_at_its_lower_bound_saves_loads_and_sets_back(tmp_path, periodic_env_cls):
    # A target far above what any action costs: every dual step shrinks alpha, down to the clamp.
    kwargs = dict(
        alpha=1e-2,
        target_bits=TARGET_BITS_LIMIT,
        alpha_lr=1.0,
        learning_starts=16,
        train_every=1,
        batch_size=16,
        hidden_dim=16,
    )
    env = TrajectoryEntropyWrapper(periodic_env_cls(), seed=0, **kwargs)
    seen = []
    env.reset(seed=0)
    for _ in range(80):
        *_, truncated, info = env.step(env.action_space.sample())
        seen.append(info["terl_alpha"])
        if truncated:
            env.reset()
    assert env.trainer.num_updates > 40
    # From the first update (the 16th step) on, every dual step lowers alpha: nothing freezes it.
    assert seen[15] == pytest.approx(1e-2) and np.all(np.diff(seen[15:25]) < 0)
    # The float32 clamp of log alpha holds alpha just under 1e-8.
    assert env.alpha == math.exp(float(np.float32(math.log(ALPHA_BOUNDS[0])))) < ALPHA_BOUNDS[0]
    path = env.save(tmp_path / "model.pt")
    other = TrajectoryEntropyWrapper(periodic_env_cls(), seed=1, **kwargs)
    other.load(path)
    assert other.alpha == env.alpha
    env.alpha = env.alpha
    other.alpha = other.alpha
    assert other.alpha == env.alpha
    with pytest.raises(ValueError, match=r"under target_bits alpha must be in \[1e-08, 1\]"):
        env.alpha = 2.0


def test_a_starting_alpha_at_the_bounds_saves_and_loads(tmp_path, periodic_env_cls):
    for alpha in ALPHA_BOUNDS:
        env = TrajectoryEntropyWrapper(periodic_env_cls(), alpha=alpha, target_bits=0.0, seed=0)
        path = env.save(tmp_path / f"{alpha}.pt")
        other = TrajectoryEntropyWrapper(periodic_env_cls(), alpha=alpha, target_bits=0.0)
        other.load(path)
        assert other.alpha == env.alpha == pytest.approx(alpha, rel=1e-12)
    with pytest.raises(ValueError, match="starting alpha must be in"):
        TrajectoryEntropyWrapper(periodic_env_cls(), alpha=1.5, target_bits=0.0)


def test_load_keeps_the_learning_rates_of_the_wrappers_config(tmp_path, periodic_env_cls):
    kwargs = dict(alpha=1e-2, target_bits=-20.0, learning_starts=16, train_every=1, batch_size=16)
    env = TrajectoryEntropyWrapper(
        periodic_env_cls(), seed=0, learning_rate=1e-3, alpha_lr=0.05, **kwargs
    )
    _run(env, 60)
    path = env.save(tmp_path / "model.pt")
    other = TrajectoryEntropyWrapper(
        periodic_env_cls(), seed=1, learning_rate=2e-4, alpha_lr=0.01, **kwargs
    )
    other.load(path)
    trainer = other.trainer
    assert [g["lr"] for g in trainer.optimizer.param_groups] == [2e-4]
    assert [g["lr"] for g in trainer._alpha_dual.optimizer.param_groups] == [0.01]
    # The moments and step counts still come from the file.
    saved, loaded = env.trainer.optimizer.state_dict(), trainer.optimizer.state_dict()
    for s, t in zip(saved["state"].values(), loaded["state"].values(), strict=True):
        torch.testing.assert_close(s["exp_avg"], t["exp_avg"])
        assert float(s["step"]) == float(t["step"]) > 0
    assert trainer._alpha_dual.optimizer.state_dict()["state"][0]["step"] > 0
