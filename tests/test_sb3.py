"""The Stable-Baselines3 integration (the ``sb3`` extra) on real SB3 agents and DMC physics."""

from __future__ import annotations

import csv
import math
import runpy
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip(
    "stable_baselines3",
    reason='the "sb3" extra is not installed: pip install -e ".[sb3]" '
    "(the README's install command includes it)",
)

from stable_baselines3 import SAC
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from terl_wrappers import TrajectoryEntropyWrapper, make_env
from terl_wrappers.integrations.sb3 import TerlCallback, TerlReplayBuffer, TerlVecEnvWrapper
from terl_wrappers.online_trainer import TerlConfig

REPO = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def short_cheetah():
    return make_env("dm_control/cheetah-run-v0", record_statistics=False, max_episode_steps=250)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_sb3_sac_trains_on_a_terl_wrapped_dmc_task_and_logs_both_returns(tmp_path):
    venv = make_vec_env(short_cheetah, n_envs=2, seed=0, monitor_dir=str(tmp_path / "monitor"))
    venv = TerlVecEnvWrapper(
        venv, alpha=1e-3, learning_starts=200, train_every=2, batch_size=64, hidden_dim=64, seed=0
    )
    model = SAC(
        "MlpPolicy",
        venv,
        learning_starts=300,
        batch_size=64,
        train_freq=4,
        policy_kwargs={"net_arch": [64, 64]},
        replay_buffer_class=TerlReplayBuffer,
        seed=0,
    )
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    actor_before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(2000, callback=TerlCallback(), log_interval=2)

    assert model.num_timesteps == 2000
    assert model._n_updates > 150  # SAC gradient updates from step 300 on
    assert venv.trainer.num_updates > 300  # TERL model updates on pooled transitions
    assert any(
        not torch.equal(a, b) for a, b in zip(actor_before, model.actor.parameters(), strict=True)
    )
    assert model.replay_buffer.terl is venv

    rows = [r for r in read_csv(tmp_path / "log" / "progress.csv") if r["rollout/ep_rew_mean"]]
    assert len(rows) == 4  # 8 episodes of 250 steps, logged every 2
    for row in rows:
        raw, shaped = (
            float(row["terl/ep_raw_return_mean"]),
            float(row["terl/ep_shaped_return_mean"]),
        )
        # make_vec_env's Monitor sits inside the TERL wrapper: SB3's own return is the raw one.
        assert float(row["rollout/ep_rew_mean"]) == pytest.approx(raw, rel=1e-4, abs=1e-3)
        assert shaped < raw - 0.1  # the bonus (alpha * log q, log q < 0 early) is in it
        assert math.isfinite(float(row["terl/ep_bits_per_step_mean"]))
    # Monitor's files (a JSON comment line, then CSV) hold the same raw returns.
    monitor_returns = [
        float(r["r"])
        for f in (tmp_path / "monitor").glob("*.monitor.csv")
        for r in csv.DictReader(f.read_text().splitlines()[1:])
    ]
    assert len(monitor_returns) == 8
    assert np.mean(monitor_returns) == pytest.approx(float(rows[-1]["rollout/ep_rew_mean"]), 1e-3)


def test_relabeling_buffer_recomputes_rewards_with_the_current_model():
    venv = TerlVecEnvWrapper(
        DummyVecEnv([short_cheetah]), alpha=0.01, learning_starts=32, train_every=1, batch_size=32
    )
    buffer = TerlReplayBuffer(500, venv.observation_space, venv.action_space, device="cpu")
    buffer.attach(venv)
    obs = venv.reset()
    rng = np.random.default_rng(0)
    for step in range(120):
        if step == 100:
            venv.freeze()
        action = rng.uniform(-1, 1, (1, 6)).astype(np.float32)
        next_obs, reward, done, infos = venv.step(action)
        buffer.add(obs, next_obs, action, reward, done, infos)
        obs = next_obs
    frozen_rows = np.arange(101, 120)  # rewards stored with the frozen model's bonus
    samples = buffer._get_samples(frozen_rows)
    np.testing.assert_allclose(
        samples.rewards.numpy().ravel(), buffer.rewards[frozen_rows, 0], rtol=1e-5, atol=1e-5
    )
    early_rows = np.arange(1, 20)  # collected by the untrained model
    relabeled = buffer._get_samples(early_rows).rewards.numpy().ravel()
    assert not np.allclose(relabeled, buffer.rewards[early_rows, 0], atol=1e-3)
    np.testing.assert_array_equal(buffer.prev_actions[1:120, 0], buffer.actions[0:119, 0])
    assert buffer.episode_starts[0, 0] and not buffer.episode_starts[1:120].any()


def test_relabeling_stays_exact_after_the_resets_of_a_second_and_a_resumed_learn(
    tmp_path, periodic_env_cls
):
    # Episodes of 50 steps, learn() calls of 30 vector steps (60 timesteps of 2 envs): each call
    # after the first begins with SB3's reset() in mid-episode, which no done flag announces.
    venv = TerlVecEnvWrapper(
        DummyVecEnv([lambda: periodic_env_cls(episode_length=50)] * 2),
        alpha=0.5,
        seed=0,
        bonus_before_first_update=True,  # the frozen model never updates: pay its bonus anyway
    )
    venv.freeze()  # a fixed model: relabeling must give back each collected bonus
    sac = dict(learning_starts=40, batch_size=16, policy_kwargs={"net_arch": [16, 16]}, seed=0)
    model = SAC("MlpPolicy", venv, replay_buffer_class=TerlReplayBuffer, **sac)
    model.learn(60, callback=TerlCallback())
    model.learn(60, callback=TerlCallback())  # reset_num_timesteps=True: a reset()
    model.save(tmp_path / "sac.zip")
    model.save_replay_buffer(tmp_path / "replay.pkl")
    resumed = SAC.load(tmp_path / "sac.zip", env=venv)
    resumed.load_replay_buffer(tmp_path / "replay.pkl")
    resumed.learn(60, callback=TerlCallback(), reset_num_timesteps=False)  # a reset(), too
    assert resumed._n_updates > 0  # SAC trained on relabeled batches as well

    buffer = resumed.replay_buffer
    assert buffer.pos == 90 and buffer.terl is venv
    starts = buffer.episode_starts[:90]
    assert starts[[0, 30, 60]].all() and starts.sum() == 6  # the three reset()s, nothing else
    assert not buffer.prev_actions[[0, 30, 60]].any()  # the zero start action
    np.testing.assert_array_equal(buffer.prev_actions[1:30], buffer.actions[0:29])
    for env in range(2):
        bonus = venv.relabel_bonus(
            buffer.observations[:90, env],
            buffer.actions[:90, env],
            buffer.next_observations[:90, env],
            buffer.prev_actions[:90, env],
            episode_start=starts[:, env],
            normalized_actions=True,
        )
        collected = buffer.rewards[:90, env] - buffer.raw_rewards[:90, env]
        np.testing.assert_allclose(bonus, collected, rtol=1e-5, atol=1e-5)
        assert np.abs(collected).min() > 1e-3  # the bonus is there to be compared


def test_per_env_wrappers_through_make_vec_env_give_shaped_rewards_and_raw_monitor_returns():
    venv = make_vec_env(
        lambda: make_env(
            "dm_control/walker-walk-v0", record_statistics=False, max_episode_steps=20
        ),
        n_envs=2,
        seed=0,
        wrapper_class=TrajectoryEntropyWrapper,
        wrapper_kwargs={"alpha": 0.01, "seed": 0, "bonus_before_first_update": True},
    )
    venv.reset()
    raw_sum = np.zeros(2)
    for _ in range(20):
        _, rewards, dones, infos = venv.step(np.zeros((2, 6), np.float32))
        for i, info in enumerate(infos):
            assert rewards[i] == pytest.approx(info["terl_raw_reward"] + info["terl_bonus"])
            raw_sum[i] += info["terl_raw_reward"]
    assert dones.all()
    for i, info in enumerate(infos):
        assert info["episode"]["r"] == pytest.approx(raw_sum[i], abs=1e-4)  # Monitor: raw
        assert info["terl_episode"]["raw_return"] == pytest.approx(raw_sum[i], abs=1e-4)
        assert info["terl_episode"]["shaped_return"] != pytest.approx(raw_sum[i], abs=1e-3)


def test_terl_vec_env_matches_single_wrappers_across_episode_ends(periodic_env_cls):
    venv = TerlVecEnvWrapper(
        DummyVecEnv([lambda n=n: periodic_env_cls(episode_length=n) for n in (3, 5)]),
        alpha=0.1,
        seed=0,
    )
    venv.freeze()
    singles = []
    for n in (3, 5):
        single = TrajectoryEntropyWrapper(periodic_env_cls(episode_length=n), alpha=0.1)
        single.trainer.load_state_dict(venv.trainer.state_dict())
        single.freeze()
        single.reset()
        singles.append(single)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(12):
        actions = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
        _, rewards, dones, infos = venv.step(actions)
        assert rewards.dtype == np.float32
        for i, single in enumerate(singles):
            _, reward, terminated, truncated, info = single.step(actions[i])
            assert infos[i]["terl_log_q"] == pytest.approx(info["terl_log_q"], rel=1e-5, abs=1e-4)
            assert rewards[i] == pytest.approx(reward, rel=1e-5, abs=1e-4)
            assert dones[i] == (terminated or truncated)
            if dones[i]:
                assert infos[i]["terl_episode"]["length"] == info["terl_episode"]["length"]
                single.reset()


def test_terl_vec_env_takes_a_config_and_refuses_unknown_settings(periodic_env_cls):
    config = TerlConfig(alpha=0.1, train_every=3, hidden_dim=32)
    venv = TerlVecEnvWrapper(DummyVecEnv([periodic_env_cls] * 2), config, seed=5)
    assert venv.config == replace(config, seed=5)
    assert venv.trainer.training.train_every == 6 and venv.model.config.hidden_dim == 32
    with pytest.raises(TypeError, match="unknown TERL setting 'train_evry'"):
        TerlVecEnvWrapper(DummyVecEnv([periodic_env_cls]), train_evry=2)


def test_sb3_check_env_passes_on_the_frozen_wrapper():
    env = TrajectoryEntropyWrapper(make_env("dm_control/cheetah-run-v0"), alpha=1e-3, seed=0)
    env.freeze()
    check_env(env, warn=True)


def test_sb3_example_runs(tmp_path):
    namespace = runpy.run_path(str(REPO / "examples" / "sb3_sac_dmc.py"))
    summary = namespace["main"](
        [
            "--total-timesteps",
            "400",
            "--learning-starts",
            "200",
            "--terl-learning-starts",
            "200",
            "--n-envs",
            "2",
            "--episode-steps",
            "50",
            "--log-dir",
            str(tmp_path),
        ]
    )
    assert summary["sac_updates"] > 0 and summary["terl_updates"] > 0
    assert summary["episodes"] >= 4
