"""Generic network pieces that the entropy model and the SAC core both build on.

ReLU MLPs with the SAC code base's initialization, the tanh bound on a log standard deviation,
the diagonal Gaussian log density, and the forward pass of such an MLP in NumPy on views of its
parameters (faster than torch for the single states of a step loop).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import TypeVar

import numpy as np
import torch
from torch import nn

#: ``0.5 log(2 pi)``, the per-dimension constant of a Gaussian log density.
HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_ArrayOrTensor = TypeVar("_ArrayOrTensor", np.ndarray, torch.Tensor)
_Layers = list[tuple[np.ndarray, np.ndarray]]


def mlp(in_dim: int, hidden_dim: int, out_dim: int, num_layers: int) -> nn.Sequential:
    """A ReLU MLP with ``num_layers`` linear layers and orthogonal initialization.

    Orthogonal weights and zero biases follow the SAC code base the paper builds on.

    Args:
        in_dim: Size of the input.
        hidden_dim: Width of every hidden layer.
        out_dim: Size of the output.
        num_layers: Number of linear layers (``num_layers - 1`` hidden layers).

    Returns:
        ``Linear, ReLU, ..., Linear``: the layout :func:`mlp_views` reads.
    """
    dims = [in_dim] + [hidden_dim] * (num_layers - 1) + [out_dim]
    layers: list[nn.Module] = []
    for i, (d_in, d_out) in enumerate(itertools.pairwise(dims)):
        linear = nn.Linear(d_in, d_out)
        nn.init.orthogonal_(linear.weight)
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if i < num_layers - 1:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def mlp_forward(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``net(x)`` for a batch ``(B, in_dim)`` through an :func:`mlp`, without the module calls.

    A ``Linear`` of a 2-D input is ``torch.addmm(bias, x, weight.t())`` and an in-place ``ReLU``
    is ``torch.relu_``; calling those directly runs the same operations (the same values and
    gradients, bit for bit) and skips two Python calls per layer, which a training step pays a
    few times. Any other layer, or an input that is not 2-D, goes through the modules.
    """
    if x.dim() != 2:
        return net(x)
    for module in net:
        if type(module) is nn.Linear and module.bias is not None:
            x = torch.addmm(module.bias, x, module.weight.t())
        elif type(module) is nn.ReLU and module.inplace:
            x = torch.relu_(x)
        else:
            x = module(x)
    return x


def squash_log_std(raw: _ArrayOrTensor, low: float, high: float) -> _ArrayOrTensor:
    """Map an unbounded network output smoothly into ``[low, high]`` (tanh, as pytorch_sac).

    Takes a tensor or, for the NumPy inference paths, an array.
    """
    tanh = np.tanh if isinstance(raw, np.ndarray) else torch.tanh
    half_range = 0.5 * (high - low)
    return (low + half_range) + half_range * tanh(raw)


def gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Diagonal Gaussian log density summed over the last dimension."""
    z = (x - mean) * torch.exp(-log_std)
    # -(0.5 z^2 + log_std) per dimension; the constant is added once, after the sum.
    per_dim = torch.addcmul(log_std, z, z, value=0.5)
    return torch.rsub(per_dim.sum(dim=-1), -x.shape[-1] * HALF_LOG_2PI)


def linear_layers(net: nn.Sequential) -> _Layers:
    """The ``(weight, bias)`` of each :class:`torch.nn.Linear` of ``net`` as NumPy arrays.

    Views of the parameters on the CPU, copies elsewhere; :func:`mlp_views` checks that views
    are possible and the layout is :func:`mlp`'s.
    """
    return [
        (m.weight.detach().cpu().numpy(), m.bias.detach().cpu().numpy())
        for m in net
        if isinstance(m, nn.Linear)
    ]


def mlp_views(net: nn.Module) -> _Layers | None:
    """NumPy views of the ``(weight, bias)`` of each layer of a ReLU MLP as :func:`mlp` builds it.

    The views share memory with the parameters, so optimizer steps show through. ``None`` where
    that cannot hold or the module is something else: parameters off the CPU or not float32, or
    another architecture.
    """
    if type(net) is not nn.Sequential or len(net) % 2 == 0:
        return None
    for i, module in enumerate(net):
        expected = nn.Linear if i % 2 == 0 else nn.ReLU
        if type(module) is not expected:
            return None
        if expected is nn.Linear:
            weight, bias = module.weight, module.bias
            if bias is None or any(
                t.device.type != "cpu" or t.dtype != torch.float32 for t in (weight, bias)
            ):
                return None
    return linear_layers(net)  # on the CPU, these arrays are views


def mlp_forward_numpy(layers: Sequence[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """One input vector through ReLU layers given as NumPy ``(weight, bias)`` pairs."""
    last = len(layers) - 1
    for i, (weight, bias) in enumerate(layers):
        x = weight @ x + bias
        if i < last:
            np.maximum(x, 0.0, out=x)
    return x


def mlp_forward_numpy_batch(
    layers: Sequence[tuple[np.ndarray, np.ndarray]], x: np.ndarray
) -> np.ndarray:
    """A batch ``(B, in_dim)`` through ReLU layers given as NumPy ``(weight, bias)`` pairs.

    Meant for small batches (one row per sub-environment of a vector step).
    """
    # Features-by-batch layout: ``weight @ h`` reads the weights as stored. ``x @ weight.T`` on
    # the transposed view is several times slower for small batches with OpenBLAS.
    h = np.ascontiguousarray(x.T)
    last = len(layers) - 1
    for i, (weight, bias) in enumerate(layers):
        h = weight @ h
        h += bias[:, None]
        if i < last:
            np.maximum(h, 0.0, out=h)
    return h.T
