"""Bits per step under a run's own predictor and under one shared predictor."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import torch

from terl_wrappers import EntropyModelConfig, TrajectoryEntropyModel
from terl_wrappers.analysis.predictability import (
    measure_predictability,
    read_predictability,
    write_predictability,
)
from terl_wrappers.rl import EvalResult, Policy, SquashedGaussianActor, save_policy


def fake_run(root, name, method, actions_of, *, terl_model=None, episodes=4, length=60):
    """A run folder on Pendulum-v1 whose evaluation actions are ``actions_of(states)``."""
    folder = root / name
    folder.mkdir()
    rng = np.random.default_rng(len(name))
    phase = np.arange(episodes * length) * 0.2
    states = np.stack([np.cos(phase), np.sin(phase), rng.normal(size=phase.size)], 1)
    states = states.astype(np.float32)
    actions = actions_of(states, rng).astype(np.float32)
    lengths = np.full(episodes, length)
    EvalResult(
        returns=np.zeros(episodes),
        lengths=lengths,
        states=states,
        actions=actions,
        rewards=np.zeros(len(states)),
    ).save(folder / "eval_trajectories.npz")
    summary = {"algorithm": method, "env_id": "Pendulum-v1", "seed": 1}
    (folder / "summary.json").write_text(json.dumps(summary))
    actor = SquashedGaussianActor(3, 1, 16)
    encoder, extra = None, None
    if terl_model is not None:
        encoder = {"kind": "terl", "config": terl_model.config.to_dict()}
        extra = {"entropy_model": terl_model.state_dict()}
    save_policy(
        folder / "model.pt",
        Policy(actor),
        algorithm=method,
        env_id="Pendulum-v1",
        encoder=encoder,
        extra=extra,
    )
    return folder


def test_the_shared_predictor_ranks_predictable_actions_below_random_ones(tmp_path):
    torch.manual_seed(0)
    own = TrajectoryEntropyModel(EntropyModelConfig(obs_dim=3, action_dim=1))
    # Pendulum's actions span [-2, 2]: a function of the phase, or noise.
    fake_run(
        tmp_path,
        "pendulum__steady__seed1",
        "sac_terl",
        lambda s, rng: 2 * np.tanh(s[:, :1]),
        terl_model=own,
    )
    fake_run(
        tmp_path, "pendulum__erratic__seed1", "sac", lambda s, rng: rng.uniform(-2, 2, (len(s), 1))
    )
    results = {r.run: r for r in measure_predictability(tmp_path, epochs=400)}
    steady, erratic = results["pendulum__steady__seed1"], results["pendulum__erratic__seed1"]
    assert steady.shared_bits < erratic.shared_bits - 1.0
    assert steady.steps == erratic.steps == 2 * 59  # the held-out half of 4 episodes of 60 steps
    assert math.isfinite(steady.own_bits) and math.isnan(erratic.own_bits)  # SAC has no own
    assert (steady.method, erratic.method) == ("steady", "erratic")  # from the folder names

    path = write_predictability(results.values(), tmp_path / "bits.csv")
    back = {r.run: r for r in read_predictability(path)}
    assert back["pendulum__steady__seed1"].shared_bits == pytest.approx(
        steady.shared_bits, rel=1e-5
    )
    assert math.isnan(back["pendulum__erratic__seed1"].own_bits)


def test_a_run_needs_two_evaluation_episodes(tmp_path):
    fake_run(tmp_path, "pendulum__one__seed1", "sac", lambda s, rng: 0 * s[:, :1], episodes=1)
    with pytest.raises(ValueError, match="at least 2 evaluation episodes"):
        measure_predictability(tmp_path, max_updates=10)


def _steady(s, rng):
    return 2 * np.tanh(s[:, :1])


def test_a_run_with_non_finite_states_is_left_out_and_named(tmp_path):
    for seed in (1, 2):
        fake_run(tmp_path, f"pendulum__steady__seed{seed}", "sac", _steady)
    bad = fake_run(tmp_path, "pendulum__diverged__seed1", "sac", _steady)
    with np.load(bad / "eval_trajectories.npz") as data:
        arrays = dict(data)
    arrays["states"][70, 2] = np.nan  # episode 1 (of 60 steps each) diverged
    np.savez(bad / "eval_trajectories.npz", **arrays)

    with pytest.warns(UserWarning, match="pendulum__diverged__seed1 left out") as caught:
        results = measure_predictability(tmp_path, max_updates=20)
    said = str(caught[0].message)
    assert str(bad / "eval_trajectories.npz") in said
    assert "states hold 1 NaN and 0 infinite value(s) in 1 step(s), the first at step 70 " in said
    assert "(episode 1)" in said
    # One run's NaN made every run's shared bits NaN; now the others stay finite.
    assert sorted(r.run for r in results) == ["pendulum__steady__seed1", "pendulum__steady__seed2"]
    assert all(math.isfinite(r.shared_bits) for r in results)

    skipped = []
    results = measure_predictability(
        tmp_path, max_updates=20, on_bad_run=lambda run, err: skipped.append(run.run)
    )
    assert skipped == ["pendulum__diverged__seed1"] and len(results) == 2


def test_unreadable_or_mismatched_files_are_named_with_what_to_do(tmp_path):
    from terl_wrappers.io import UnreadableFileError

    folder = fake_run(tmp_path, "pendulum__cut__seed1", "sac", _steady)
    npz = folder / "eval_trajectories.npz"
    npz.write_bytes(npz.read_bytes()[:100])  # truncated: was a raw BadZipFile
    with pytest.raises(
        UnreadableFileError, match=re.escape(f"evaluation trajectories {npz} cannot be read")
    ):
        measure_predictability(folder, max_updates=5)

    folder = fake_run(tmp_path, "pendulum__wide__seed1", "sac", _steady)
    npz = folder / "eval_trajectories.npz"
    with np.load(npz) as data:
        arrays = dict(data)
    arrays["states"] = np.concatenate([arrays["states"], arrays["states"][:, :1]], axis=1)
    np.savez(npz, **arrays)  # states of 4 numbers, where Pendulum observes 3
    with pytest.raises(
        ValueError, match=re.escape(f"{npz} hold states of 4 and actions of 1 numbers")
    ):
        measure_predictability(folder, max_updates=5)


def test_a_policy_file_without_what_the_own_bits_need_is_named(tmp_path):
    folder = fake_run(tmp_path, "pendulum__tensor__seed1", "sac", _steady)
    torch.save(torch.zeros(3), folder / "model.pt")  # was an AttributeError
    with pytest.raises(
        ValueError, match=re.escape(f"policy file {folder / 'model.pt'} holds a Tensor")
    ):
        measure_predictability(folder, max_updates=5)

    torch.manual_seed(0)
    own = TrajectoryEntropyModel(EntropyModelConfig(obs_dim=3, action_dim=1))
    folder = fake_run(tmp_path, "pendulum__terl__seed1", "sac_terl", _steady, terl_model=own)
    state = torch.load(folder / "model.pt", weights_only=True)
    state["extra"] = {}
    torch.save(state, folder / "model.pt")  # was a KeyError: 'entropy_model'
    with pytest.raises(ValueError, match="is a TERL policy without its entropy model"):
        measure_predictability(folder, max_updates=5)


def test_a_csv_of_another_kind_is_not_read_as_bits(tmp_path):
    from terl_wrappers.analysis.robustness import COLUMNS

    path = tmp_path / "robustness.csv"
    path.write_text(",".join(COLUMNS) + "\nr,walker-walk,sac,1,none,0.0,0,1.0,9\n")
    with pytest.raises(ValueError, match=re.escape(f"{path} is not a predictability CSV")):
        read_predictability(path)  # was KeyError: 'own_bits'
