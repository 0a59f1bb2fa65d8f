"""The wrapper path of the study: SB3 SAC with TrajectoryEntropyWrapper, exported and resumed."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3", reason="needs the sb3 extra: pip install -e '.[sb3]'")

from terl_wrappers.analysis.runs import RunInfo
from terl_wrappers.rl import load_policy

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "sb3_study.py"
TINY = [
    "--max-episode-steps",
    "100",
    "--eval-episodes",
    "1",
    "--no-progress",
    "--terl-learning-starts",
    "100",
]


@pytest.fixture(scope="module")
def study():
    spec = importlib.util.spec_from_file_location("sb3_study", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["sb3_study"] = module
    spec.loader.exec_module(module)
    return module


def run(study, *flags: str):
    import tyro

    return study.main(tyro.cli(study.Args, args=[*TINY, *flags]))


def test_sb3_terl_run_writes_a_run_folder_the_analysis_reads_and_resumes(study, tmp_path):
    out = ["--output-dir", str(tmp_path), "--torch-threads", "1"]
    every = ["--eval-every", "200", "--checkpoint-every", "200"]
    first = run(study, "--total-timesteps", "300", *every, *out)
    folder = tmp_path / "walker-walk__sb3_sac_terl__seed1"
    assert first["terl_updates"] > 0 and first["steps"] == 300
    assert (folder / "sb3_checkpoint" / "step.json").is_file()
    info = RunInfo.from_folder(folder)
    assert (info.method, info.task) == ("sb3_sac_terl", "walker-walk")

    # The exported policy acts as SB3's deterministic policy does.
    from stable_baselines3 import SAC

    sac = SAC.load(folder / "sac.zip", device="cpu")
    policy, meta = load_policy(folder / "model.pt")
    assert meta["algorithm"] == "sb3_sac_terl"
    obs = np.random.default_rng(0).normal(size=(5, 24)).astype(np.float32)
    sb3_actions, _ = sac.predict(obs, deterministic=True)
    ours = np.stack([policy.act(o, deterministic=True) for o in obs])
    np.testing.assert_allclose(ours, sb3_actions, atol=1e-5)

    # Resume from the step-200 checkpoint to a longer run.
    # Two final evaluation episodes: the own bits below train on one and score the other.
    resumed = run(
        study, "--total-timesteps", "400", "--resume", *every, *out, "--eval-episodes", "2"
    )
    assert resumed["steps"] == 400
    assert json.loads((folder / "summary.json").read_text())["steps"] == 400
    with pytest.raises(FileExistsError, match="finished run"):
        run(study, "--total-timesteps", "400", *every, *out)
    assert torch.load(folder / "model.pt", weights_only=True)["algorithm"] == "sb3_sac_terl"

    # The wrapper's final model is kept with the policy: the run's own bits can be measured.
    from terl_wrappers.analysis.predictability import measure_predictability

    assert (folder / "terl_model.pt").is_file()
    (bits,) = measure_predictability(folder, max_updates=20)
    assert np.isfinite(bits.own_bits) and np.isfinite(bits.shared_bits)


def test_the_bonus_is_paid_from_the_first_step_when_asked(study, tmp_path):
    # The first walker study's SB3 arm ran without warm-up: the flag reproduces it.
    out = ["--output-dir", str(tmp_path), "--eval-every", "150", "--total-timesteps", "150"]
    warm = run(study, *out, "--run-name", "warm")
    early = run(study, *out, "--run-name", "early", "--bonus-before-first-update")
    assert warm["args"]["bonus_before_first_update"] is False
    assert early["args"]["bonus_before_first_update"] is True
    # SB3 learns from step 100 on: the shaped rewards differ, so do the policies.
    weights = [load_policy(tmp_path / name / "model.pt")[0].actor for name in ("warm", "early")]
    first, second = (next(w.parameters()).detach() for w in weights)
    assert not torch.equal(first, second)


def test_plain_sb3_run_and_target_bits(study, tmp_path):
    out = ["--output-dir", str(tmp_path), "--eval-every", "150", "--total-timesteps", "150"]
    plain = run(study, "--no-terl", *out)
    assert plain["algorithm"] == "sb3_sac" and "alpha" not in plain
    auto = run(study, "--target-bits", "-30", "--alpha", "0.01", *out)
    assert auto["args"]["target_bits"] == -30 and auto["alpha"] > 0


@pytest.mark.parametrize("run_name", ["../../escaped", "..", ".", "", "/tmp/elsewhere", "a/b"])
def test_a_run_name_that_is_not_one_folder_name_is_refused(study, tmp_path, run_name):
    output_dir = tmp_path / "runs" / "sweep"
    with pytest.raises(ValueError, match=r"--run-name .*: a run's name is one folder name"):
        run(study, "--output-dir", str(output_dir), "--run-name", run_name)
    assert not any(tmp_path.iterdir())  # nothing written, inside --output-dir or out of it
