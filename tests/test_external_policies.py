"""Policies the project did not train: a Python callable and an imported SB3 model, analysed."""

from __future__ import annotations

import numpy as np
import pytest

from terl_wrappers import make_env
from terl_wrappers.rl import EVAL_SEED, evaluate, load_policy
from terl_wrappers.rl.external import CallablePolicy, import_sb3_run
from terl_wrappers.spaces import ActionNormalizer

ENV_ID = "dm_control/walker-walk-v0"


def test_a_callable_is_evaluated_by_the_projects_evaluation_loop():
    env = make_env(ENV_ID, max_episode_steps=30)
    weights = np.random.default_rng(0).normal(size=(24, 6)) * 0.3
    policy = CallablePolicy(lambda obs: np.tanh(obs @ weights), env.action_space)
    result = evaluate(policy, env, ActionNormalizer(env.action_space), episodes=2, seed=EVAL_SEED)
    assert result.lengths.tolist() == [30, 30]
    # What the env got is the function's action (within float32 rounding).
    first = result.states[0]
    np.testing.assert_allclose(result.actions[0], np.tanh(first @ weights), atol=1e-6)
    bad = CallablePolicy(lambda obs: np.zeros(5), env.action_space)
    with pytest.raises(ValueError, match=r"shape \(5,\); the env's action space has shape \(6,\)"):
        bad.act(first)
    with pytest.raises(TypeError, match="must be callable"):
        CallablePolicy("not a function", env.action_space)


@pytest.fixture(scope="module")
def sb3_model(tmp_path_factory):
    sb3 = pytest.importorskip("stable_baselines3")
    env = make_env(ENV_ID, max_episode_steps=50)
    model = sb3.SAC("MlpPolicy", env, learning_starts=50, batch_size=32, seed=0, device="cpu",
                    policy_kwargs={"net_arch": [32, 32]})  # fmt: skip
    model.learn(120)
    path = tmp_path_factory.mktemp("sb3") / "my_sac.zip"
    model.save(path)
    return model, path


def test_an_sb3_model_imported_as_a_run_is_read_by_every_analysis_command(
    sb3_model, tmp_path, capsys
):
    from terl_wrappers.cli import main

    model, path = sb3_model
    folder = import_sb3_run(path, ENV_ID, tmp_path / "runs", method="my_sac", seed=7,
                            eval_episodes=2)  # fmt: skip
    assert folder.name == "walker-walk__my_sac__seed7"
    policy, meta = load_policy(folder / "model.pt")
    assert meta["algorithm"] == "my_sac" and meta["env_id"] == ENV_ID
    obs = np.random.default_rng(1).normal(size=24).astype(np.float32)
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(policy.act(obs), expected, atol=1e-6)  # SAC acts on [-1, 1]

    runs = str(tmp_path / "runs")
    assert main(["evaluate", runs, "--perturbations", "mass", "--mass-scales", "1.5",
                 "--episodes", "1", "--max-episode-steps", "20", "--no-progress",
                 "-o", str(tmp_path / "r.csv")]) == 0  # fmt: skip
    assert main(["compress", runs, "-o", str(tmp_path / "c.csv")]) == 0
    assert main(["smoothness", runs, "-o", str(tmp_path / "s.csv")]) == 0
    out = capsys.readouterr().out
    assert "my_sac" in out and "2 episodes of 1 run" in out

    with pytest.raises(FileExistsError, match="holds a run already"):
        import_sb3_run(path, ENV_ID, tmp_path / "runs", method="my_sac", seed=7)
    # The command line: another seed's run beside it, and the same refusal as a usage error.
    argv = ["import-sb3", str(path), "--env-id", ENV_ID, "--method", "my_sac", "-o", runs,
            "--eval-episodes", "1"]  # fmt: skip
    assert main([*argv, "--seed", "8"]) == 0
    assert (tmp_path / "runs" / "walker-walk__my_sac__seed8" / "model.pt").is_file()
    assert main([*argv, "--seed", "8"]) == 2
    assert "holds a run already" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"observations of shape \(24,\).*has \(17,\)"):
        import_sb3_run(path, "dm_control/cheetah-run-v0", tmp_path / "other", method="x", seed=0)
    (tmp_path / "not.zip").write_bytes(b"PK nothing")
    with pytest.raises(ValueError, match="not a Stable-Baselines3 model file"):
        import_sb3_run(tmp_path / "not.zip", ENV_ID, tmp_path / "other", method="x", seed=0)
