"""The SAC core's networks: a tanh-squashed Gaussian actor and fused twin critics."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from typing import Any

import torch
from torch import nn

from terl_wrappers.layers import mlp, mlp_forward, squash_log_std


class SquashedGaussianActor(nn.Module):
    """``pi(a | x) = tanh(N(mu(x), sigma(x)))`` over actions normalized to ``[-1, 1]``.

    ``x`` is the raw state for SAC and the latent ``z = e(s)`` for TERL. The log standard
    deviation is squashed by tanh into ``[log_std_min, log_std_max]`` (pytorch_sac's choice).

    Args:
        input_dim: Size of the actor's input.
        action_dim: Size of the action.
        hidden_dim: Width of the hidden layers.
        log_std_min: Lower bound of the log standard deviation (the paper: -10).
        log_std_max: Upper bound of the log standard deviation (the paper: 2).
        hidden_layers: Number of hidden layers (SAC and TERL: 2; RPC's head on z: 0, linear).

    Attributes:
        config: The constructor's arguments, saved with the policy to rebuild it.
        net: The MLP from the input to the mean and raw log std.
    """

    def __init__(
        self,
        input_dim: int,
        action_dim: int,
        hidden_dim: int = 256,
        log_std_min: float = -10.0,
        log_std_max: float = 2.0,
        hidden_layers: int = 2,
    ) -> None:
        super().__init__()
        if hidden_layers < 0:
            raise ValueError(f"hidden_layers must be >= 0, got {hidden_layers}")
        self.config = {
            "input_dim": input_dim,
            "action_dim": action_dim,
            "hidden_dim": hidden_dim,
            "log_std_min": log_std_min,
            "log_std_max": log_std_max,
            "hidden_layers": hidden_layers,
        }
        self.net = mlp(input_dim, hidden_dim, 2 * action_dim, num_layers=hidden_layers + 1)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and bounded log standard deviation of the pre-tanh Gaussian."""
        mean, raw_log_std = mlp_forward(self.net, x).chunk(2, dim=-1)
        return mean, squash_log_std(raw_log_std, self.log_std_min, self.log_std_max)

    def sample(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterized action and its log-probability (summed over dimensions)."""
        mean, log_std = self(x)
        noise = torch.randn_like(mean)
        pre_tanh = mean + noise * log_std.exp()
        action = torch.tanh(pre_tanh)
        return action, squashed_log_prob(noise, log_std, pre_tanh)

    def log_prob(self, x: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Log-probability of given actions in ``(-1, 1)`` (clamped away from the edges)."""
        mean, log_std = self(x)
        clipped = action.clamp(-1.0 + 1e-6, 1.0 - 1e-6)
        pre_tanh = torch.atanh(clipped)
        noise = (pre_tanh - mean) * torch.exp(-log_std)
        return squashed_log_prob(noise, log_std, pre_tanh)

    def deterministic(self, x: torch.Tensor) -> torch.Tensor:
        """The mean action ``tanh(mu(x))``, used at evaluation."""
        return torch.tanh(self(x)[0])


class GaussianEncoder(nn.Module):
    """RPC's stochastic encoder ``e(z | s) = N(mu(s), diag(sigma(s)^2))``.

    Calling the module gives the mean (what a deterministic policy acts on); :meth:`sample`
    draws a reparameterized ``z``. The standard deviation is squashed into
    ``[std_min, std_max]`` in log space.

    Args:
        obs_dim: Size of the flat state.
        latent_dim: Size of ``z`` (RPC: 10).
        hidden_dim: Width of the two hidden layers.
        std_min: Smallest standard deviation (RPC: 0.1).
        std_max: Largest standard deviation (RPC: 10).

    Attributes:
        config: The constructor's arguments, saved with the policy to rebuild it.
        net: The MLP from the state to the mean and raw log std of ``z``.
        log_std_bounds: ``(log std_min, log std_max)``.
    """

    def __init__(
        self,
        obs_dim: int,
        latent_dim: int = 10,
        hidden_dim: int = 256,
        std_min: float = 0.1,
        std_max: float = 10.0,
    ) -> None:
        super().__init__()
        if not 0 < std_min < std_max:
            raise ValueError(f"need 0 < std_min < std_max, got {std_min}, {std_max}")
        self.config = {
            "obs_dim": obs_dim,
            "latent_dim": latent_dim,
            "hidden_dim": hidden_dim,
            "std_min": std_min,
            "std_max": std_max,
        }
        self.net = mlp(obs_dim, hidden_dim, 2 * latent_dim, num_layers=3)
        self.log_std_bounds = (math.log(std_min), math.log(std_max))

    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and standard deviation of ``e(z | s)``."""
        mean, raw = self.net(obs).chunk(2, dim=-1)
        return mean, squash_log_std(raw, *self.log_std_bounds).exp()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The mean of ``e(z | s)``, what a deterministic policy acts on."""
        return self.distribution(obs)[0]

    def sample(self, obs: torch.Tensor) -> torch.Tensor:
        """A reparameterized ``z ~ e(z | s)``."""
        mean, std = self.distribution(obs)
        return mean + std * torch.randn_like(mean)


def gaussian_kl(
    mean_p: torch.Tensor, std_p: torch.Tensor, mean_q: torch.Tensor, std_q: torch.Tensor
) -> torch.Tensor:
    """``KL(N(mean_p, std_p^2) || N(mean_q, std_q^2))`` of diagonal Gaussians, summed over the
    last dimension (nats).

    Example:
        >>> import torch
        >>> zero, one = torch.zeros(1, 2), torch.ones(1, 2)
        >>> gaussian_kl(one, one, zero, one)  # two dims, each (1 - 0)^2 / 2
        tensor([1.])
    """
    var_ratio = (std_p / std_q).pow(2)
    mahalanobis = ((mean_p - mean_q) / std_q).pow(2)
    return 0.5 * (var_ratio + mahalanobis - 1.0 - var_ratio.log()).sum(dim=-1)


def squashed_log_prob(
    noise: torch.Tensor, log_std: torch.Tensor, pre_tanh: torch.Tensor
) -> torch.Tensor:
    """``log N(u; mu, sigma) - sum log(1 - tanh(u)^2)`` written with the standardized noise.

    With ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``, stable for large ``|u|``, each
    dimension contributes ``-(0.5 noise^2 + log_std - 2 (u + softplus(-2u)))`` plus constants,
    which are added once after the sum (fewer operations on the hot path).
    """
    stable = pre_tanh + nn.functional.softplus(-2.0 * pre_tanh)
    per_dim = torch.addcmul(torch.sub(log_std, stable, alpha=2.0), noise, noise, value=0.5)
    constant = noise.shape[-1] * (0.5 * math.log(2 * math.pi) + 2.0 * math.log(2.0))
    return torch.rsub(per_dim.sum(dim=-1), -constant)


class TwinQ(nn.Module):
    """Two Q-networks evaluated as one batched network.

    The members' weights are stacked, so each layer is one batched matrix product (bias
    included) instead of two products and two additions. ``forward`` returns
    shape ``(2, B)``; take ``.min(0)`` for the clipped double-Q value.

    Args:
        obs_dim: Size of the state the critics read (TERL and RPC: the raw state).
        action_dim: Size of the normalized action.
        hidden_dim: Width of the two hidden layers.
        num_critics: Ensemble size (2 for SAC).

    Attributes:
        num_critics: Ensemble size.
        config: The constructor's arguments.
        weights: Per layer, the members' stacked weights, ``(num_critics, d_in, d_out)``.
        biases: Per layer, the members' stacked biases, ``(num_critics, 1, d_out)``.
    """

    def __init__(
        self, obs_dim: int, action_dim: int, hidden_dim: int = 256, num_critics: int = 2
    ) -> None:
        super().__init__()
        self.num_critics = num_critics
        self.config = {
            "obs_dim": obs_dim,
            "action_dim": action_dim,
            "hidden_dim": hidden_dim,
            "num_critics": num_critics,
        }
        dims = [obs_dim + action_dim, hidden_dim, hidden_dim, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in itertools.pairwise(dims):
            weight = torch.empty(num_critics, d_in, d_out)
            for member in range(num_critics):
                weight[member] = nn.init.orthogonal_(torch.empty(d_out, d_in)).T
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(torch.zeros(num_critics, 1, d_out)))

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q-values of all members, shape ``(num_critics, B)``."""
        # The shared input is broadcast to every member (a view, not a copy), so every layer is
        # one batched product whose output is contiguous, with the bias added in the same call.
        h = torch.cat([obs, action], dim=-1).expand(self.num_critics, -1, -1)
        last = len(self.weights) - 1
        for layer, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            if layer:
                h = h.relu_()
            if layer == last and torch.is_grad_enabled() and h.shape[-2] >= _SCALAR_HEAD_MIN_ROWS:
                # The one-column head with a cheaper backward; the same forward and gradients.
                h = _ScalarHead.apply(bias, h, weight)
            else:
                h = torch.baddbmm(bias, h, weight)
        return h.squeeze(-1)


_SCALAR_HEAD_MIN_ROWS = 64
"""Batches from which :class:`_ScalarHead` is used: below, its own cost as a Python autograd
function (about 0.1 ms a call on the project's CPU) is more than its backward saves."""


class _ScalarHead(torch.autograd.Function):
    """``torch.baddbmm(bias, h, weight)`` for the critics' one-column head, with a faster backward.

    Autograd's backward of that call is two batched products of a single column or a single
    inner dimension, which torch's batched CPU path runs at about 1 GFLOP/s (on the project's
    CPU, at batch 256: about 200 and 300 us, against 15 us for the element-wise multiply and 40
    for the two products below). Here the input's gradient is the outer product as an
    element-wise multiply (each element is one product either way) and the weight's gradient
    one matrix-vector product per member. Each is used only where, at its first call for a
    given shape and memory layout, it gave the batched call's result bit for bit on this
    machine (:func:`_same_as`); else the batched call runs. The bias's gradient is left to
    autograd, which reduces the broadcast gradient as it does for ``baddbmm``. The forward is
    the same call, so the values, the gradients and a seeded run's numbers are those of plain
    autograd.
    """

    @staticmethod
    def forward(
        ctx: Any, bias: torch.Tensor, h: torch.Tensor, weight: torch.Tensor
    ) -> torch.Tensor:
        ctx.save_for_backward(h, weight)
        return torch.baddbmm(bias, h, weight)

    @staticmethod
    def backward(
        ctx: Any, grad: torch.Tensor
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor | None]:
        h, weight = ctx.saved_tensors
        need_bias, need_h, need_weight = ctx.needs_input_grad
        grad_h = grad_weight = None
        if need_h:  # (C, B, 1) x (C, 1, D): an outer product per member
            grad_h = _same_as(
                ("outer", grad, weight),
                lambda: grad * weight.transpose(1, 2),
                lambda: grad.bmm(weight.transpose(1, 2)),
            )
        if need_weight:  # (C, D, B) x (C, B, 1): a matrix-vector product per member
            grad_weight = _same_as(
                ("column", h, grad),
                lambda: _per_member_mm(h.transpose(1, 2), grad),
                lambda: h.transpose(1, 2).bmm(grad),
            )
        return grad if need_bias else None, grad_h, grad_weight


def _per_member_mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a.bmm(b)`` as one ``torch.mm`` per member (batch entry)."""
    out = a.new_empty(a.shape[0], a.shape[1], b.shape[2])
    for member in range(a.shape[0]):
        torch.mm(a[member], b[member], out=out[member])
    return out


_FAST_IS_EXACT: dict[tuple[Any, ...], bool] = {}
"""Per shape and layout: whether a fast path of :class:`_ScalarHead` matched its reference."""


def _same_as(
    signature: tuple[Any, ...],
    fast: Callable[[], torch.Tensor],
    reference: Callable[[], torch.Tensor],
) -> torch.Tensor:
    """``fast()`` where it has given ``reference()`` bit for bit, else ``reference()``.

    The first call for a ``signature`` (a name and the tensors whose shape, memory layout,
    dtype and device pick the kernels) computes both and keeps the answer: matrix kernels sum
    in an order fixed by those, not by the values, so one comparison on real data settles it
    (a first call on NaNs finds them unequal and keeps the reference).
    """
    name, *tensors = signature
    key = (name, *((t.shape, t.stride(), t.dtype, t.device) for t in tensors))
    exact = _FAST_IS_EXACT.get(key)
    if exact is None:
        expected, got = reference(), fast()
        _FAST_IS_EXACT[key] = bool(
            expected.shape == got.shape
            and torch.equal(expected, got)
            and torch.equal(expected.signbit(), got.signbit())
        )
        return expected
    return fast() if exact else reference()


@torch.no_grad()
def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """``target <- (1 - tau) target + tau online`` for every parameter, in one fused op."""
    torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)
