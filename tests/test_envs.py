from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from terl_wrappers import (
    PAPER_DMC_TASKS,
    TrajectoryEntropyWrapper,
    make_env,
    paper_alpha,
    select_mujoco_gl,
)


@pytest.mark.parametrize("name", sorted(PAPER_DMC_TASKS))
def test_every_paper_dmc_task_builds_with_the_documented_dims(name):
    task = PAPER_DMC_TASKS[name]
    env = make_env(task.env_id, seed=0)
    assert env.observation_space.shape == (task.obs_dim,)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.shape == (task.action_dim,)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (task.obs_dim,) and obs.dtype == np.float32
    obs, reward, *_ = env.step(env.action_space.sample())
    assert obs.dtype == np.float32 and np.isfinite(obs).all() and np.isfinite(reward)


def test_paper_alpha_per_task(monkeypatch):
    assert paper_alpha("dm_control/walker-walk-v0") == paper_alpha("walker-walk") == 1e-4
    assert paper_alpha("dm_control/cheetah-run-v0") == 1e-5
    assert {t.alpha for n, t in PAPER_DMC_TASKS.items() if n != "walker-walk"} == {1e-5}
    assert paper_alpha("terl/H1Walk-v0") == paper_alpha("HalfCheetah-v5") == 1e-5
    # The table is the one source: an entry changed there is what paper_alpha gives.
    hopper = PAPER_DMC_TASKS["hopper-stand"]
    monkeypatch.setitem(PAPER_DMC_TASKS, "hopper-stand", dataclasses.replace(hopper, alpha=3e-3))
    assert paper_alpha(hopper.env_id) == paper_alpha("hopper-stand") == 3e-3


def test_mujoco_gl_is_egl_without_a_display_unless_chosen(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("DISPLAY", raising=False)
    assert select_mujoco_gl() == "egl"
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert select_mujoco_gl() == "osmesa"
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setenv("DISPLAY", ":0")
    assert select_mujoco_gl() is None  # MuJoCo's default (GLFW) on a display


def test_make_env_wraps_with_terl_and_keeps_raw_return_in_episode_statistics():
    env = make_env(
        "dm_control/hopper-stand-v0",
        terl_alpha=1e-2,
        terl_kwargs={"seed": 0, "bonus_before_first_update": True},
        max_episode_steps=25,
    )
    assert isinstance(env, TrajectoryEntropyWrapper)
    env.reset(seed=0)
    for _ in range(25):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
    assert truncated and not terminated
    assert info["episode"]["r"] == pytest.approx(info["terl_episode"]["raw_return"])
    assert info["terl_episode"]["shaped_return"] != pytest.approx(info["episode"]["r"])


def test_make_env_handles_gymnasium_mujoco_ids():
    env = make_env("HalfCheetah-v5", seed=0, terl_alpha=1e-5)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (17,) and obs.dtype == np.float32


def test_make_env_records_video(tmp_path):
    env = make_env(
        "dm_control/cheetah-run-v0",
        video_folder=tmp_path,
        video_episode_trigger=lambda episode: True,
        max_episode_steps=10,
        render_kwargs={"width": 64, "height": 48},
    )
    env.reset(seed=0)
    for _ in range(10):
        env.step(env.action_space.sample())
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_unknown_id_names_the_paper_tasks():
    with pytest.raises(gym.error.Error, match="dm_control/walker-walk-v0"):
        make_env("dm_control/walker-sprint-v0")
