"""The compiled single-step kernels: NumPy's semantics, and a cache that loads in a new process."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from terl_wrappers import step_kernels


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_reduce_sum_adds_in_numpy_add_reduce_order(dtype):
    # Short sums, the eight-accumulator blocks and the halving above 128 entries.
    rng = np.random.default_rng(0)
    for n in [*range(1, 300), 511, 1000, 1031, 4099]:
        x = (rng.normal(size=n) * 10.0 ** rng.uniform(-3, 3, n)).astype(dtype)
        assert step_kernels.reduce_sum(x) == np.add.reduce(x), n


def test_all_finite_tests_every_entry():
    for dtype in (np.float32, np.float64):
        assert step_kernels.all_finite(np.zeros(0, dtype))
        assert step_kernels.all_finite(np.full(151, 3e38, dtype))
        for bad in (np.nan, np.inf, -np.inf):
            x = np.ones(67, dtype)
            x[66] = bad
            assert not step_kernels.all_finite(x)
            assert not step_kernels.all_finite(x[::-1])  # a strided view


def test_encode_keeps_nan_as_numpy_relu_does():
    rng = np.random.default_rng(1)
    weights = tuple(rng.normal(size=s).astype(np.float32) for s in [(8, 4), (8, 8), (3, 8)])
    biases = tuple(rng.normal(size=s[0]).astype(np.float32) for s in [(8,), (8,), (3,)])
    hidden = (np.empty(8, np.float32), np.empty(8, np.float32))
    obs = np.array([1.0, np.nan, 0.0, -1.0], np.float32)
    z = step_kernels.encode(weights, biases, hidden, obs, np.empty(3, np.float32))
    assert np.isnan(z).all()
    obs[1] = 0.5
    z = step_kernels.encode(weights, biases, hidden, obs, np.empty(3, np.float32))
    x = obs
    for w, b in zip(weights[:-1], biases[:-1], strict=True):
        x = np.maximum(w @ x + b, 0.0)
    np.testing.assert_allclose(z, weights[-1] @ x + biases[-1], rtol=1e-6, atol=1e-6)


_SCORE = """
import numpy as np, torch
from terl_wrappers import EntropyModelConfig, NumpyEntropyModel, TrajectoryEntropyModel
torch.manual_seed(0)
fast = NumpyEntropyModel(TrajectoryEntropyModel(EntropyModelConfig(obs_dim=24, action_dim=9)))
obs = np.linspace(-1, 1, 24, dtype=np.float32)
z = fast.encode(obs)
action = np.linspace(-0.9, 0.9, 9, dtype=np.float32)
print(repr(fast.log_prob(z, action, fast.encode(obs[::-1].copy()), action[::-1].copy())))
"""


def test_a_new_process_loads_the_compiled_cache_and_scores_the_same(tmp_path):
    # The first process compiles into an empty cache, the second loads it (a cached function
    # that Numba cannot reload, such as a recursive one, crashes the second).
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    runs = [
        subprocess.run(
            [sys.executable, "-c", _SCORE], env=env, capture_output=True, text=True, check=True
        ).stdout
        for _ in range(2)
    ]
    assert any(tmp_path.rglob("*.nbi")), "nothing was cached"
    assert runs[0] == runs[1]
    assert np.isfinite(float(runs[0]))


def test_wrong_sizes_raise_instead_of_reading_past_the_arrays():
    import torch

    from terl_wrappers import EntropyModelConfig, NumpyEntropyModel, TrajectoryEntropyModel

    torch.manual_seed(0)
    fast = NumpyEntropyModel(TrajectoryEntropyModel(EntropyModelConfig(obs_dim=5, action_dim=3)))
    with pytest.raises(ValueError, match="does not fit the encoder"):
        fast.encode(np.zeros(4, np.float32))
    z, a = fast.encode(np.zeros(5, np.float32)), np.zeros(3, np.float32)
    assert np.isfinite(fast.log_prob(z, a, z, a))
    for args in [(z[:-1], a, z, a), (z, a, z[:-1], a), (z, a[:-1], z, a), (z, a, z, a[:-1])]:
        with pytest.raises(ValueError, match="do not fit the predictor"):
            fast.log_prob(*args)
