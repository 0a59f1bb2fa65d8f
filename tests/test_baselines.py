"""The baselines' pieces: LZ-SAC's compression cost and action windows, RPC's encoder and KL."""

from __future__ import annotations

import bz2
import math
import zlib

import lz4.frame
import numpy as np
import pytest
import torch

from terl_wrappers.rl import (
    CompressionCost,
    GaussianEncoder,
    Policy,
    ReplayBuffer,
    SquashedGaussianActor,
    gaussian_kl,
    load_policy,
    save_policy,
)


def by_hand(rows: np.ndarray, compress=lz4.frame.compress) -> int:
    """Compressed size of actions quantized as LZ-SAC does: floor(100 a) as float32 bytes."""
    return len(compress(np.floor(100 * rows).astype(np.float32).tobytes()))


def test_compression_cost_matches_hand_computed_byte_counts():
    rng = np.random.default_rng(0)
    history = rng.uniform(-1, 1, (3, 30, 6)).astype(np.float32)
    history[0] = 0.25  # a constant history ...
    actions = np.stack(
        [
            np.full(6, 0.25, np.float32),  # ... and the same action again: no new bytes
            rng.uniform(-1, 1, 6).astype(np.float32),  # a random action after random ones
            history[2, -1],  # repeats the last action of a random history
        ]
    )
    valid = np.array([30, 30, 12])  # sample 2: only its last 12 rows are its history
    costs = CompressionCost("lz4")(history, valid, actions)

    expected = [
        by_hand(history[b, 30 - valid[b] :]) - by_hand(np.vstack([history[b, 30 - valid[b] :], a]))
        for b, a in enumerate(actions)
    ]
    np.testing.assert_array_equal(costs, expected)
    assert costs[0] == 0  # a repeated action costs nothing
    assert costs[1] <= -16  # 24 bytes of fresh float32 symbols barely compress
    assert costs[1] < costs[2] <= 0


def test_compression_cost_ignores_padding_and_supports_every_codec():
    rng = np.random.default_rng(1)
    history = rng.uniform(-1, 1, (2, 10, 4)).astype(np.float32)
    actions = rng.uniform(-1, 1, (2, 4)).astype(np.float32)
    garbage = history.copy()
    garbage[:, :6] = 123.0  # rows outside the valid part must not matter
    valid = np.array([4, 0])
    for codec, compress in [
        ("lz4", lz4.frame.compress),
        ("zlib", zlib.compress),
        ("bz2", bz2.compress),
    ]:
        cost = CompressionCost(codec)
        np.testing.assert_array_equal(cost(history, valid, actions), cost(garbage, valid, actions))
        empty = by_hand(history[1, :0], compress) - by_hand(actions[1:], compress)
        assert cost(history, valid, actions)[1] == empty  # no history at an episode's first step
    with pytest.raises(ValueError, match="codec"):
        CompressionCost("zstd")
    with pytest.raises(ValueError, match="valid"):
        CompressionCost()(history, np.array([11, 0]), actions)
    with pytest.raises(ValueError, match="expected history"):
        CompressionCost()(history[0], valid, actions)


def fill(rb: ReplayBuffer, episode_lengths: list[int]) -> list[tuple[int, int]]:
    """Store episodes whose action i of episode e is [e, i]; return (episode, step) per add."""
    added = []
    for e, n in enumerate(episode_lengths):
        for t in range(n):
            action = np.array([e, t], np.float32)
            rb.add(np.zeros(1, np.float32), action, 0.0, np.zeros(1, np.float32), False,
                   np.zeros(2, np.float32), episode_step=t)  # fmt: skip
            added.append((e, t))
    return added


def test_action_windows_never_cross_episodes_or_overwritten_slots():
    rb = ReplayBuffer(obs_dim=1, action_dim=2, capacity=8)
    added = fill(rb, [3, 4, 5])  # 12 transitions in 8 slots: adds 0-3 were overwritten
    length = 4
    windows, valid = rb.action_windows(torch.arange(8), length)
    assert windows.shape == (8, length + 1, 2)
    for slot in range(8):
        position = slot + 8 if slot < 4 else slot  # add k went to slot k % 8
        episode, step = added[position]
        np.testing.assert_array_equal(windows[slot, -1], [episode, step])  # a_t itself
        # Valid: earlier steps of the same episode that are still stored, at most L.
        expected = min(step, position - 4, length)
        assert valid[slot] == expected, (slot, episode, step)
        for back in range(1, expected + 1):
            np.testing.assert_array_equal(windows[slot, -1 - back], [episode, step - back])
    assert valid[4] == 0  # episode 1, step 1: its step 0 was overwritten
    assert valid[3] == 4  # episode 2, step 4: a full window
    with pytest.raises(ValueError, match="length"):
        rb.action_windows(torch.arange(8), 0)
    with pytest.raises(ValueError, match="episode_step"):
        zeros = np.zeros(2, np.float32)
        rb.add(zeros[:1], zeros, 0.0, zeros[:1], False, zeros, episode_step=-1)


def test_gaussian_kl_matches_the_closed_form_and_torch():
    # One dimension by hand: KL(N(1, 2^2) || N(0, 1)) = log(1/2) + (4 + 1) / 2 - 1/2 = 2 - log 2.
    kl = gaussian_kl(
        torch.tensor([[1.0]]), torch.tensor([[2.0]]), torch.zeros(1, 1), torch.ones(1, 1)
    )
    assert kl.item() == pytest.approx(2.0 - math.log(2.0))
    g = torch.Generator().manual_seed(0)
    mp, mq = torch.randn(5, 10, generator=g), torch.randn(5, 10, generator=g)
    sp, sq = torch.rand(5, 10, generator=g) + 0.1, torch.rand(5, 10, generator=g) + 0.1
    reference = torch.distributions.kl_divergence(
        torch.distributions.Normal(mp, sp), torch.distributions.Normal(mq, sq)
    ).sum(-1)
    torch.testing.assert_close(gaussian_kl(mp, sp, mq, sq), reference)
    assert torch.all(gaussian_kl(mp, sp, mp, sp).abs() < 1e-6)  # zero for equal distributions


def test_rpc_policy_round_trips_and_acts_on_the_mean_when_deterministic(tmp_path):
    torch.manual_seed(0)
    encoder = GaussianEncoder(obs_dim=5, latent_dim=3, hidden_dim=16)
    _, std = encoder.distribution(torch.randn(64, 5))
    assert torch.all((std >= 0.1 - 1e-6) & (std <= 10.0 + 1e-5))
    policy = Policy(SquashedGaussianActor(3, 2, hidden_layers=0), encoder=encoder)
    assert len(policy.actor.net) == 1  # RPC's head on z is linear
    path = save_policy(tmp_path / "model.pt", policy, algorithm="sac_rpc", env_id="x",
                       encoder={"kind": "rpc", "config": encoder.config})  # fmt: skip
    loaded, meta = load_policy(path)
    obs = np.random.default_rng(0).normal(size=5).astype(np.float32)
    np.testing.assert_array_equal(loaded.act(obs), policy.act(obs))
    assert meta["algorithm"] == "sac_rpc"
    # Acting stochastically samples z as well as the action: two draws differ.
    assert not np.array_equal(
        loaded.act(obs, deterministic=False), loaded.act(obs, deterministic=False)
    )
    with pytest.raises(ValueError, match="std_min"):
        GaussianEncoder(obs_dim=5, std_min=1.0, std_max=0.5)
