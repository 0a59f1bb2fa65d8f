"""Compiled single-sample forwards of the entropy model: one call per encode or ``log q``.

The wrapper scores every environment step with one encoder pass and one predictor pass on a
single vector. In NumPy that is about 30 calls of 0.7-1 us each around six small matrix-vector
products, so the calls, not the arithmetic, set the cost. Here each pass is one Numba-compiled
function: the products stay BLAS ``gemv`` calls (those NumPy's ``np.dot`` makes), and the bias,
ReLU, input concatenation and Gaussian density run as plain loops in between.

The functions are compiled on first use and cached on disk (``cache=True``), so a process pays
about 0.5 s once to load them, and a fresh install about 2 s once to compile them.

The latents are those of NumPy's ``ReLU(weight @ x + bias)`` chain, bit for bit where Numba and
NumPy reach the same BLAS kernels. ``log q`` follows NumPy's float32 operations in their order
(the sum of log standard deviations in :func:`numpy.add.reduce`'s pairwise order), but
``tanh`` and ``exp`` are LLVM's, which differ from NumPy's vectorized ones by up to one unit in
the last place, so ``log q`` differs from a NumPy evaluation in its last bits.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# numpy.add.reduce's pairwise summation (over all entries) switches from a plain loop to eight
# accumulators at this length and splits in halves above its block size (numpy/_core loops_utils).
_UNROLL = 8
_PAIRWISE_BLOCK = 128


@njit(cache=True)
def _block_sum(a, start, n):
    # 1 <= n <= _PAIRWISE_BLOCK. NumPy starts a short sum from 0.0; starting from the first
    # entry differs only in the sign of an all-zero sum.
    if n < _UNROLL:
        total = a[start]
        for i in range(start + 1, start + n):
            total += a[i]
        return total
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = _UNROLL
    blocked = n - n % _UNROLL
    while i < blocked:
        j = start + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += _UNROLL
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        total += a[start + i]
        i += 1
    return total


@njit(cache=True)
def _pairwise_sum(a, start, n):
    # NumPy halves a long sum (each half a multiple of 8 long) until the blocks are short. The
    # halving runs on explicit stacks, since Numba's on-disk cache mishandles recursion
    # (numba/numba#6713: a segfault when the cached function is loaded).
    if n <= _PAIRWISE_BLOCK:
        return _block_sum(a, start, n)
    depth = 2 * 64
    starts = np.empty(depth, np.int64)
    lengths = np.empty(depth, np.int64)
    split = np.zeros(depth, np.bool_)
    sums = np.empty(depth, a.dtype)
    top, filled = 1, 0
    starts[0], lengths[0] = start, n
    while top:
        top -= 1
        s, m = starts[top], lengths[top]
        if m <= _PAIRWISE_BLOCK:
            sums[filled] = _block_sum(a, s, m)
            filled += 1
        elif split[top]:
            filled -= 1
            sums[filled - 1] += sums[filled]  # IEEE addition commutes: left + right
        else:
            half = m // 2
            half -= half % _UNROLL
            split[top] = True
            starts[top + 1], lengths[top + 1], split[top + 1] = s, half, False
            starts[top + 2], lengths[top + 2], split[top + 2] = s + half, m - half, False
            top += 3
    return sums[0]


@njit(cache=True)
def reduce_sum(a):
    """``numpy.add.reduce(a)`` of a non-empty 1-D array, in its pairwise order."""
    return _pairwise_sum(a, 0, a.shape[0])


@njit(cache=True)
def _relu_mlp_into(weights, biases, hidden, x, out):
    # ReLU keeps NaN (as np.maximum does): a NaN is not below zero.
    for layer in range(len(weights) - 1):
        y = np.dot(weights[layer], x)
        bias, h = biases[layer], hidden[layer]
        for i in range(h.shape[0]):
            v = y[i] + bias[i]
            h[i] = 0.0 if v < 0.0 else v
        x = h
    y = np.dot(weights[-1], x)
    bias = biases[-1]
    for i in range(out.shape[0]):
        out[i] = y[i] + bias[i]


@njit(cache=True)
def encode(weights, biases, hidden, obs, out):
    """``z = e(s)`` of one observation into ``out``; ``hidden`` holds a buffer per hidden layer."""
    # Compiled loops do not check bounds: a wrong size must stop here, not read past an array.
    if obs.shape[0] != weights[0].shape[1] or out.shape[0] != weights[-1].shape[0]:
        raise ValueError("the observation or the latent buffer does not fit the encoder")
    _relu_mlp_into(weights, biases, hidden, obs, out)
    return out


@njit(cache=True)
def log_prob(weights, biases, hidden, scratch, constants, z, action, next_z, prev_action):
    """``log q(a_t | z_t, z_{t+1}, a_{t-1})`` of one step, in the weights' dtype, in nats.

    ``scratch`` holds the predictor's input and output and the density's two intermediates
    (``2 * latent + 5 * a`` entries). ``constants`` is, in the model's dtype, ``-half_range``
    and ``-(low + half_range)`` of the log-std squash (``a`` entries each: ``-log std`` is their
    ``tanh(raw)``-weighted sum, the squash negated exactly), then ``-0.5`` and ``a * log(2 pi) /
    2`` (a Python float would promote the float32 arithmetic to float64).
    """
    latent, a = z.shape[0], action.shape[0]
    width = 2 * latent + a
    if (
        next_z.shape[0] != latent
        or prev_action.shape[0] != a
        or width != weights[0].shape[1]
        or 2 * a != weights[-1].shape[0]
        or scratch.shape[0] < width + 4 * a
        or constants.shape[0] != 2 * a + 2
    ):
        raise ValueError("the latents, actions or buffers do not fit the predictor")
    inputs = scratch[:width]
    out = scratch[width : width + 2 * a]
    neg_log_std = scratch[width + 2 * a : width + 3 * a]
    scaled = scratch[width + 3 * a : width + 4 * a]
    inputs[:latent] = z
    inputs[latent : 2 * latent] = next_z
    inputs[2 * latent :] = prev_action
    _relu_mlp_into(weights, biases, hidden, inputs, out)
    for i in range(a):
        neg_log_std[i] = np.tanh(out[a + i]) * constants[i] + constants[a + i]
        scaled[i] = (action[i] - out[i]) * np.exp(neg_log_std[i])
    neg_half, log_norm = constants[2 * a], constants[2 * a + 1]
    return neg_half * np.dot(scaled, scaled) + reduce_sum(neg_log_std) - log_norm


@njit(cache=True)
def all_finite(x):
    """Whether every entry of a 1-D array is finite."""
    for v in x:
        if not np.isfinite(v):
            return False
    return True


@njit(cache=True)
def normalize(action, center, inv_half_range, out):
    """``clip((float32(action) - center) * inv_half_range, -1, 1)`` into ``out``, NaN kept.

    The float32 operations of ``ActionNormalizer`` in their order; the clip is
    ``minimum(maximum(x, -1), 1)``.
    """
    for i in range(out.shape[0]):
        v = (np.float32(action[i]) - center[i]) * inv_half_range[i]
        if v < -1.0:
            v = -1.0
        elif v > 1.0:
            v = 1.0
        out[i] = v
    return out
