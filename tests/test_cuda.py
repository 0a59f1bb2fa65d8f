"""The CUDA path of the four scripts and of the wrapper (skipped where there is no CUDA device)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

# pytest puts tests/ on sys.path (rootdir-relative imports of a folder without __init__.py).
from test_scripts import SCRIPT_NAMES, load_script, tiny_args

from terl_wrappers import TrajectoryEntropyWrapper
from terl_wrappers.envs import make_env
from terl_wrappers.rl import load_policy

pytestmark = pytest.mark.requires("cuda")


@pytest.mark.parametrize("name", SCRIPT_NAMES)
def test_script_trains_on_cuda_and_its_policy_acts_on_the_cpu(tmp_path, name):
    script = load_script(name)
    summary = script.main(script.Args(**tiny_args(tmp_path), device="cuda"))
    run_dir = tmp_path / f"cheetah-run__{name}__seed1"
    assert json.loads((run_dir / "summary.json").read_text()) == summary
    assert np.isfinite(summary["eval_return_mean"])
    policy, _ = load_policy(run_dir / "model.pt")
    assert {p.device.type for p in policy.parameters()} == {"cpu"}
    states = np.load(run_dir / "eval_trajectories.npz")["states"]
    assert np.isfinite(policy.act(states[0])).all()


def test_a_cuda_run_resumes_from_its_checkpoint(tmp_path):
    script = load_script("sac_terl")
    args = tiny_args(tmp_path, device="cuda")
    script.main(script.Args(**{**args, "total_timesteps": 300}))  # a checkpoint at step 200
    summary = script.main(script.Args(**args, resume=True))
    assert summary["steps"] == 400 and np.isfinite(summary["eval_return_mean"])


def test_the_wrapper_trains_its_model_on_cuda(tmp_path):
    env = TrajectoryEntropyWrapper(
        make_env("dm_control/cheetah-run-v0", max_episode_steps=100),
        alpha=1e-2,
        learning_starts=64,
        batch_size=32,
        device="cuda",
    )
    assert {p.device.type for p in env.model.parameters()} == {"cuda"}
    env.reset(seed=0)
    env.action_space.seed(0)
    log_q = []
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        log_q.append(info["terl_log_q"])
        if terminated or truncated:
            env.reset()
    assert np.isfinite(log_q).all()
    assert env.trainer.num_updates > 0
    # A model trained on CUDA loads into a wrapper on the CPU.
    path = env.save(tmp_path / "terl_model.pt")
    on_cpu = TrajectoryEntropyWrapper(make_env("dm_control/cheetah-run-v0"), device="cpu")
    on_cpu.load(path)
    assert on_cpu.trainer.num_updates == env.trainer.num_updates
    for trained, loaded in zip(env.model.parameters(), on_cpu.model.parameters(), strict=True):
        torch.testing.assert_close(trained.cpu(), loaded)
    env.close()
    on_cpu.close()
