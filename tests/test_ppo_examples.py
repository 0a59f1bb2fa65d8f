"""PPO with TERL: the examples at tiny settings, and finished_episodes for every kind of loop."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from terl_wrappers import TrajectoryEntropyVectorWrapper, TrajectoryEntropyWrapper
from terl_wrappers.episodes import TerlEpisode, finished_episodes

REPO = Path(__file__).resolve().parents[1]


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(
        f"example_{name}", REPO / "examples" / f"{name}.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up
    spec.loader.exec_module(module)
    return module


def scalars(folder: Path, tag: str) -> list[float]:
    (events,) = folder.glob("events.out.tfevents.*")
    accumulator = EventAccumulator(str(events), size_guidance={"scalars": 0})
    accumulator.Reload()
    return [e.value for e in accumulator.Scalars(tag)]


@pytest.mark.parametrize("env_id", ["Walker2d-v5", "dm_control/walker-walk-v0"])
def test_cleanrl_style_ppo_logs_raw_and_shaped_returns(tmp_path, env_id):
    ppo = load_example("ppo_terl")
    args = ppo.Args(
        env_id=env_id,
        total_timesteps=768,
        num_envs=2,
        num_steps=128,
        num_minibatches=4,
        update_epochs=1,
        max_episode_steps=40,
        terl_learning_starts=100,
        output_dir=str(tmp_path),
        run_name="run",
    )
    summary = ppo.main(args)
    assert summary["steps"] == 768 and summary["episodes"] >= 2
    raw = scalars(tmp_path / "run", "charts/episodic_return")
    shaped = scalars(tmp_path / "run", "charts/shaped_return")
    assert len(raw) == len(shaped) == summary["episodes"]
    # After the model's first update the bonus is on: shaped differs from raw.
    assert any(abs(r - s) > 1e-6 for r, s in zip(raw, shaped, strict=True))
    assert np.isfinite(scalars(tmp_path / "run", "terl/bits_per_step")).all()


def test_sb3_ppo_keeps_vecnormalize_outside_terl(tmp_path):
    pytest.importorskip("stable_baselines3")
    example = load_example("sb3_ppo_terl")
    summary = example.main(
        [
            "--total-timesteps", "256", "--n-steps", "64", "--n-envs", "2", "--batch-size", "32",
            "--episode-steps", "30", "--terl-learning-starts", "64", "--log-dir", str(tmp_path),
        ]
    )  # fmt: skip
    assert summary["steps"] == 256 and summary["terl_updates"] > 0
    # SB3's Monitor sees raw rewards: walker-walk's are in [0, 1] per step, 30 steps an episode.
    assert 0.0 <= summary["mean_raw_return"] <= 30.0
    assert {p.name for p in tmp_path.iterdir()} >= {"ppo.zip", "vec_normalize.pkl", "terl_model.pt"}


def run_until_episodes(envs, steps: int = 30) -> list[TerlEpisode]:
    envs.reset(seed=0)
    found = []
    for _ in range(steps):
        *_, infos = envs.step(envs.action_space.sample())
        found += finished_episodes(infos)
    return found


def pendulum(limit: int):
    return gym.make("Pendulum-v1", max_episode_steps=limit)


def test_finished_episodes_reads_a_single_env():
    env = TrajectoryEntropyWrapper(pendulum(5), alpha=0.01, seed=0)
    env.reset(seed=0)
    episodes = []
    for _ in range(5):
        *_, info = env.step(env.action_space.sample())
        episodes += finished_episodes(info)
    (episode,) = episodes
    assert episode.length == 5 and episode.env_index == 0
    assert episode.shaped_return == episode.raw_return  # no bonus before the first update
    assert np.isfinite(episode.bits_per_step)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_finished_episodes_reads_vector_envs_in_both_autoreset_modes(mode):
    # Sub-envs of different lengths: 4 and 6 steps, so they finish at different steps.
    fns = [lambda: pendulum(4), lambda: pendulum(6)]
    pooled = TrajectoryEntropyVectorWrapper(
        gym.vector.SyncVectorEnv(fns, autoreset_mode=mode), alpha=0.01, seed=0
    )
    single = gym.vector.SyncVectorEnv(
        [lambda f=f: TrajectoryEntropyWrapper(f(), alpha=0.01, seed=0) for f in fns],
        autoreset_mode=mode,
    )
    for envs in (pooled, single):
        episodes = run_until_episodes(envs, steps=12)
        by_env = {i: [e.length for e in episodes if e.env_index == i] for i in (0, 1)}
        assert by_env[0][:2] == [4, 4] and by_env[1][:1] == [6], (envs, by_env)


def test_finished_episodes_refuses_what_is_not_an_info():
    assert finished_episodes({"episode": {"r": 1.0}}) == []
    with pytest.raises(TypeError, match="must be the dict that step\\(\\) returned"):
        finished_episodes([{"terl_episode": {}}])
    with pytest.raises(ValueError, match="lacks raw_return"):
        finished_episodes({"terl_episode": {"shaped_return": 1.0}})


def test_ppo_refuses_a_run_name_outside_its_output_dir():
    ppo = load_example("ppo_terl")
    with pytest.raises(ValueError, match="one folder name inside --output-dir"):
        ppo.Args(run_name="../elsewhere").validate()
