from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from terl_wrappers import EntropyModelConfig, NumpyEntropyModel, TrajectoryEntropyModel
from terl_wrappers.entropy_model import trajectory_log_q


def make_model(obs_dim: int = 5, action_dim: int = 3, seed: int = 0) -> TrajectoryEntropyModel:
    torch.manual_seed(seed)
    return TrajectoryEntropyModel(EntropyModelConfig(obs_dim=obs_dim, action_dim=action_dim))


def test_log_prob_matches_hand_computed_gaussian_density():
    model = make_model(action_dim=2)
    # Make the predictor constant: mean (0.25, -0.5), raw log std 0 -> log std = (lo + hi) / 2.
    last = model.predictor[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.25, -0.5, 0.0, 0.0]))
    lo, hi = model.config.log_std_min, model.config.log_std_max
    log_std = (lo + hi) / 2
    std = math.exp(log_std)
    action = torch.tensor([[0.1, 0.3]])
    expected = sum(
        -0.5 * ((a - m) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        for a, m in [(0.1, 0.25), (0.3, -0.5)]
    )
    obs = torch.randn(1, 5)
    got = model.log_prob(obs, action, torch.randn(1, 5), torch.zeros(1, 2))
    assert got.item() == pytest.approx(expected, rel=1e-5)
    assert model.bits(obs, action, obs, torch.zeros(1, 2)).item() == pytest.approx(
        -expected / math.log(2), rel=1e-5
    )


def test_log_prob_equals_torch_normal_summed_over_dims():
    model = make_model()
    obs, next_obs = torch.randn(8, 5), torch.randn(8, 5)
    action, prev = torch.rand(8, 3) * 2 - 1, torch.rand(8, 3) * 2 - 1
    z, next_z = model.encode(obs), model.encode(next_obs)
    mean, log_std = model.predict(z, next_z, prev)
    reference = torch.distributions.Normal(mean, log_std.exp()).log_prob(action).sum(-1)
    torch.testing.assert_close(model.log_prob(obs, action, next_obs, prev), reference)


def test_log_std_stays_within_bounds_for_extreme_inputs():
    model = make_model()
    z = torch.full((4, 30), 1e4)
    mean, log_std = model.predict(z, -z, torch.ones(4, 3))
    assert torch.isfinite(mean).all()
    assert (log_std >= model.config.log_std_min).all()
    assert (log_std <= model.config.log_std_max).all()


def test_numpy_inference_matches_torch_and_follows_weight_updates():
    model = make_model()
    fast = NumpyEntropyModel(model)
    rng = np.random.default_rng(0)
    obs, next_obs = rng.normal(size=5).astype(np.float32), rng.normal(size=5).astype(np.float32)
    action, prev = rng.uniform(-1, 1, 3).astype(np.float32), np.zeros(3, np.float32)

    def torch_log_q() -> float:
        with torch.no_grad():
            return model.log_prob(
                *(torch.from_numpy(x)[None] for x in (obs, action, next_obs, prev))
            ).item()

    def numpy_log_q() -> float:
        return fast.log_prob(fast.encode(obs), action, fast.encode(next_obs), prev)

    assert numpy_log_q() == pytest.approx(torch_log_q(), abs=1e-4)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    batch = [torch.randn(16, 5), torch.rand(16, 3), torch.randn(16, 5), torch.rand(16, 3)]
    before = numpy_log_q()
    for _ in range(5):
        optimizer.zero_grad()
        model.loss(*batch).backward()
        optimizer.step()
    assert numpy_log_q() != pytest.approx(before, abs=1e-3)
    assert numpy_log_q() == pytest.approx(torch_log_q(), abs=1e-4)


def test_network_shapes_follow_the_paper():
    model = make_model(obs_dim=17, action_dim=6)
    linears = [m for m in model.encoder if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(17, 256), (256, 256), (256, 30)]
    linears = [m for m in model.predictor if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(66, 256), (256, 256), (256, 12)]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"obs_dim": 0}, "obs_dim"),
        ({"latent_dim": -3}, "latent_dim"),
        ({"num_layers": 1}, "num_layers"),
        ({"log_std_min": 2.0, "log_std_max": -2.0}, "log_std_min"),
        ({"log_std_min": -math.inf}, "log_std_min"),
        ({"hidden_dim": True}, "hidden_dim must be a positive integer, got True"),
        ({"num_layers": 3.0}, "num_layers must be an integer >= 2"),
    ],
)
def test_config_rejects_bad_values(kwargs, match):
    base = {"obs_dim": 4, "action_dim": 2}
    with pytest.raises(ValueError, match=match):
        EntropyModelConfig(**{**base, **kwargs})


def test_config_holds_plain_python_values_for_checkpoints():
    config = EntropyModelConfig(
        obs_dim=np.int64(4), action_dim=np.int32(2), latent_dim=np.uint8(8), log_std_min=-4
    )
    assert config.to_dict() == {
        "obs_dim": 4,
        "action_dim": 2,
        "latent_dim": 8,
        "hidden_dim": 256,
        "num_layers": 3,
        "log_std_min": -4.0,
        "log_std_max": 2.0,
    }
    assert [type(v) for v in config.to_dict().values()] == [int] * 5 + [float] * 2
    with pytest.raises(TypeError, match="log_std_max must be a real number, got str"):
        EntropyModelConfig(obs_dim=4, action_dim=2, log_std_max="2")


def test_trajectory_log_q_scores_every_step_with_a_next_state_one_step_episodes_included():
    torch.manual_seed(0)
    model = TrajectoryEntropyModel(EntropyModelConfig(obs_dim=3, action_dim=2, hidden_dim=16))
    rng = np.random.default_rng(0)
    lengths = [1, 3, 1, 2]  # a one-step episode has no step with a next state
    states = rng.normal(size=(sum(lengths), 3)).astype(np.float32)
    actions = rng.uniform(-1, 1, size=(sum(lengths), 2)).astype(np.float32)

    expected, start = [], 0
    for length in lengths:
        for t in range(length - 1):
            i = start + t
            prev = actions[i - 1] if t > 0 else np.zeros(2, np.float32)
            row = [torch.as_tensor(x[None]) for x in (states[i], actions[i], states[i + 1], prev)]
            with torch.no_grad():
                expected.append(float(model.log_prob(*row)[0]))
        start += length
    log_q = trajectory_log_q(model, states, actions, lengths)
    np.testing.assert_allclose(log_q, expected, rtol=1e-5, atol=1e-6)
    assert trajectory_log_q(model, states[:1], actions[:1], [1]).shape == (0,)
    with pytest.raises(ValueError, match="sum to 6"):
        trajectory_log_q(model, states, actions, [1, 3, 2])
    with pytest.raises(ValueError, match=">= 0"):
        trajectory_log_q(model, states, actions, [7, -1])


def test_numpy_single_step_matches_the_plain_numpy_forward_and_float64():
    # The compiled encode/log_prob against the allocating NumPy forward (weight @ x + bias,
    # squash_log_std and the Gaussian in float32 operations) and against the model in float64:
    # latents to float32 rounding, log q no further from float64 than NumPy's float32 is (tanh
    # and exp round differently), and each latent a new array that later calls leave alone.
    from terl_wrappers.layers import HALF_LOG_2PI, mlp_forward_numpy, squash_log_std

    model = make_model(obs_dim=17, action_dim=6)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)  # nonzero biases
    fast = NumpyEntropyModel(model)
    exact = copy.deepcopy(model).double()
    config = model.config

    def plain_numpy(obs, action, next_obs, prev):
        z = mlp_forward_numpy(fast._encoder, obs)
        next_z = mlp_forward_numpy(fast._encoder, next_obs)
        out = mlp_forward_numpy(fast._predictor, np.concatenate((z, next_z, prev)))
        mean, raw = out[:6], out[6:]
        log_std = squash_log_std(raw, config.log_std_min, config.log_std_max)
        scaled = (action - mean) * np.exp(-log_std)
        return z, float(-0.5 * scaled.dot(scaled) - log_std.sum() - 6 * HALF_LOG_2PI)

    def float64(*step):
        with torch.no_grad():
            return exact.log_prob(*(torch.as_tensor(x, dtype=torch.float64)[None] for x in step))

    rng = np.random.default_rng(0)
    worst_numpy = worst_compiled = 0.0
    for i in range(300):
        scale = 10.0 ** rng.uniform(-2, 2)
        obs, next_obs = (rng.normal(size=(2, 17)) * scale).astype(np.float32)
        action, prev = rng.uniform(-1, 1, (2, 6)).astype(np.float32)
        prev = prev if i % 3 else prev * 0
        z_numpy, log_q_numpy = plain_numpy(obs, action, next_obs, prev)
        z, next_z = fast.encode(obs), fast.encode(next_obs)
        assert z.dtype == np.float32
        np.testing.assert_allclose(z, z_numpy, rtol=1e-6, atol=1e-6)
        log_q = fast.log_prob(z, action, next_z, prev)
        reference = float64(obs, action, next_obs, prev).item()
        size = max(abs(reference), 1.0)
        worst_numpy = max(worst_numpy, abs(log_q_numpy - reference) / size)
        worst_compiled = max(worst_compiled, abs(log_q - reference) / size)
    assert worst_numpy < 1e-5
    assert worst_compiled < 2 * worst_numpy
    first = fast.encode(np.zeros(17, np.float32))
    kept = first.copy()
    fast.encode(np.ones(17, np.float32))
    np.testing.assert_array_equal(first, kept)
