"""Bits per step under a run's own predictor and under one shared predictor."""

from __future__ import annotations

import json
import math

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
