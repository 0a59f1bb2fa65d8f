"""LZ-SAC's sequence prior: how many bytes the next action adds to a compressed action history.

Saanum et al. ("Reinforcement learning with simple sequence priors", NeurIPS 2023) reward an
agent for actions that keep its action sequence compressible:

    cost(a_{<t}, a_t) = len(C(q(a_{<t}))) - len(C(q(a_{<t} ++ a_t)))

with ``q(x) = floor(100 x)`` stored as float32 bytes and ``C`` a general-purpose compressor (lz4
frames by default). The cost is minus the bytes ``a_t`` adds: about 0 for an action that repeats
the history, about -16 to -23 bytes for a fresh random 6-D action.
"""

from __future__ import annotations

import bz2
import zlib
from collections.abc import Callable

import lz4.frame
import numpy as np

CODECS: dict[str, Callable[[bytes], bytes]] = {
    "lz4": lz4.frame.compress,
    "zlib": zlib.compress,
    "bz2": bz2.compress,
}
"""The compressors: lz4 (the original's default, about 2 ms per batch of 256 here), zlib and bz2
(20-50 times slower)."""


class CompressionCost:
    """Batched ``cost(history, action)`` of LZ-SAC (negative bytes; higher is more predictable).

    One call compresses every history of a batch twice (with and without its next action),
    straight from one contiguous buffer of quantized actions, with no copies per sample.

    Args:
        codec: ``"lz4"``, ``"zlib"`` or ``"bz2"``.
        scale: Quantization ``q(x) = floor(scale * x)``; the original uses 100.

    Attributes:
        codec: The compressor's name.
        scale: The quantization factor.

    Example:
        >>> import numpy as np
        >>> cost = CompressionCost("lz4")
        >>> history = np.full((2, 20, 3), 0.5, np.float32)
        >>> actions = np.array([[0.5, 0.5, 0.5], [0.9, -0.3, 0.1]], np.float32)
        >>> cost(history, np.array([20, 20]), actions).tolist()  # repeat vs new action
        [0.0, -5.0]
    """

    def __init__(self, codec: str = "lz4", scale: float = 100.0) -> None:
        if codec not in CODECS:
            raise ValueError(f"codec must be one of {sorted(CODECS)}, got {codec!r}")
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be finite and positive, got {scale}")
        self.codec = codec
        self.scale = float(scale)
        self._compress = CODECS[codec]

    def quantize(self, actions: np.ndarray) -> np.ndarray:
        """``floor(scale * actions)`` as float32, the symbols the compressor sees."""
        return np.floor(self.scale * np.asarray(actions, np.float32)).astype(np.float32)

    def __call__(self, history: np.ndarray, valid: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The cost of appending ``actions[b]`` to the last ``valid[b]`` actions of ``history[b]``.

        Args:
            history: ``(B, L, action_dim)``, oldest first; only the last ``valid[b]`` rows of
                sample ``b`` are its history (the rest is padding from another episode).
            valid: ``(B,)`` integers in ``[0, L]``.
            actions: ``(B, action_dim)`` next actions.

        Returns:
            ``(B,)`` float32 costs in bytes (``<= 0`` up to compressor noise).
        """
        history = np.asarray(history)
        actions = np.asarray(actions)
        if history.ndim != 3 or actions.shape != (history.shape[0], history.shape[2]):
            raise ValueError(
                f"expected history (B, L, A) and actions (B, A), got {history.shape} and "
                f"{actions.shape}"
            )
        batch, length, action_dim = history.shape
        valid = np.asarray(valid, np.int64)
        if valid.shape != (batch,) or valid.min(initial=0) < 0 or valid.max(initial=0) > length:
            raise ValueError(f"valid must be {batch} integers in [0, {length}]")
        symbols = self.quantize(np.concatenate([history, actions[:, None]], axis=1))
        buffer = memoryview(np.ascontiguousarray(symbols)).cast("B")
        row = action_dim * 4  # bytes of one quantized action
        window = (length + 1) * row
        compress, cost = self._compress, np.empty(batch, np.float32)
        for b in range(batch):
            end = b * window + length * row  # where a_t begins
            start = end - int(valid[b]) * row
            cost[b] = len(compress(buffer[start:end])) - len(compress(buffer[start : end + row]))
        return cost
