"""The encoder and action predictor whose log-likelihood bounds the trajectory entropy.

TERL (You, Wang and Liu) bounds the entropy of an action trajectory given the state trajectory,
``H(a_{1:T-1} | z_{1:T})``, from above by ``-E[sum_t log q(a_t | z_t, z_{t+1}, a_{t-1})]``, where
``z = e(s)`` is a learned encoder and ``q`` a learned action predictor. This module holds both
networks (built from the generic pieces of :mod:`terl_wrappers.layers`), the log-likelihood,
its training loss and a bits-per-step view. The wrapper and ``cleanrl_scripts/sac_terl.py`` both
use it, so the model is written once.

Actions are expected in the normalized range ``[-1, 1]`` (see
:class:`terl_wrappers.spaces.ActionNormalizer`); at the first step of an episode the predictor is
given a zero previous action.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from terl_wrappers.layers import (
    HALF_LOG_2PI,
    gaussian_log_prob,
    linear_layers,
    mlp,
    mlp_forward,
    mlp_forward_numpy_batch,
    squash_log_std,
)

LOG_2 = math.log(2.0)


@dataclass(frozen=True)
class EntropyModelConfig:
    """Shape of a :class:`TrajectoryEntropyModel`.

    Attributes:
        obs_dim: Size of the flat observation vector the encoder reads.
        action_dim: Size of the (normalized) action vector the predictor models.
        latent_dim: Size of ``z = e(s)``; the paper uses 30.
        hidden_dim: Width of every hidden layer; the paper uses 256.
        num_layers: Linear layers per network (the paper's "3-layer MLP": two hidden layers).
        log_std_min: Lower bound of the predictor's log standard deviation. Without a bound the
            log-likelihood grows without limit once the predictor becomes sharp.
        log_std_max: Upper bound of the predictor's log standard deviation.
    """

    obs_dim: int
    action_dim: int
    latent_dim: int = 30
    hidden_dim: int = 256
    num_layers: int = 3
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    def __post_init__(self) -> None:
        # Frozen: plain Python values (not NumPy scalars or bools) are written past __setattr__,
        # as checkpoints hold them (to_dict).
        for name in ("obs_dim", "action_dim", "latent_dim", "hidden_dim", "num_layers"):
            value = getattr(self, name)
            minimum = 2 if name == "num_layers" else 1
            is_int = isinstance(value, int | np.integer) and not isinstance(value, bool)
            if not is_int or value < minimum:
                wanted = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
                raise ValueError(f"{name} must be {wanted}, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("log_std_min", "log_std_max"):
            value = getattr(self, name)
            real = isinstance(value, int | float | np.integer | np.floating)
            if isinstance(value, bool) or not real:
                raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
            object.__setattr__(self, name, float(value))
        if not (
            math.isfinite(self.log_std_min)
            and math.isfinite(self.log_std_max)
            and self.log_std_min < self.log_std_max
        ):
            raise ValueError(
                "log_std_min and log_std_max must be finite with log_std_min < log_std_max, "
                f"got ({self.log_std_min}, {self.log_std_max})"
            )

    def to_dict(self) -> dict[str, int | float]:
        """The configuration as plain Python values (for checkpoints)."""
        return asdict(self)


class TrajectoryEntropyModel(nn.Module):
    """Encoder ``z = e(s)`` and Gaussian action predictor ``q(a_t | z_t, z_{t+1}, a_{t-1})``.

    Args:
        config: The networks' shape; see :class:`EntropyModelConfig`.

    Attributes:
        config: The networks' shape, as given.
        encoder: MLP from the flat state to ``z`` (``config.latent_dim`` values).
        predictor: MLP from ``[z_t, z_{t+1}, a_{t-1}]`` to the mean and raw log std of the
            Gaussian over ``a_t``.

    Example:
        >>> import torch
        >>> from terl_wrappers import EntropyModelConfig, TrajectoryEntropyModel
        >>> _ = torch.manual_seed(0)
        >>> model = TrajectoryEntropyModel(EntropyModelConfig(obs_dim=17, action_dim=6))
        >>> obs, next_obs = torch.randn(4, 17), torch.randn(4, 17)
        >>> action, prev_action = torch.rand(4, 6) * 2 - 1, torch.zeros(4, 6)
        >>> model.log_prob(obs, action, next_obs, prev_action).shape
        torch.Size([4])
        >>> loss = model.loss(obs, action, next_obs, prev_action)
        >>> loss.backward()
    """

    def __init__(self, config: EntropyModelConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.encoder = mlp(c.obs_dim, c.hidden_dim, c.latent_dim, c.num_layers)
        self.predictor = mlp(
            2 * c.latent_dim + c.action_dim, c.hidden_dim, 2 * c.action_dim, c.num_layers
        )

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """The latent state ``z = e(s)`` of a batch of flat observations."""
        return mlp_forward(self.encoder, obs)

    def predict(
        self, z: torch.Tensor, next_z: torch.Tensor, prev_action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and bounded log standard deviation of ``q(. | z_t, z_{t+1}, a_{t-1})``."""
        out = mlp_forward(self.predictor, torch.cat([z, next_z, prev_action], dim=-1))
        mean, raw_log_std = out.chunk(2, dim=-1)
        log_std = squash_log_std(raw_log_std, self.config.log_std_min, self.config.log_std_max)
        return mean, log_std

    def log_prob_latent(
        self,
        z: torch.Tensor,
        action: torch.Tensor,
        next_z: torch.Tensor,
        prev_action: torch.Tensor,
    ) -> torch.Tensor:
        """``log q(a_t | z_t, z_{t+1}, a_{t-1})`` in nats, summed over action dimensions."""
        mean, log_std = self.predict(z, next_z, prev_action)
        return gaussian_log_prob(action, mean, log_std)

    def log_prob(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        next_obs: torch.Tensor,
        prev_action: torch.Tensor,
    ) -> torch.Tensor:
        """``log q(a_t | e(s_t), e(s_{t+1}), a_{t-1})`` in nats for a batch, shape ``(B,)``.

        Both observations go through the encoder in one pass.
        """
        z, next_z = self.encode(torch.cat([obs, next_obs], dim=0)).chunk(2, dim=0)
        return self.log_prob_latent(z, action, next_z, prev_action)

    def loss(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        next_obs: torch.Tensor,
        prev_action: torch.Tensor,
    ) -> torch.Tensor:
        """Mean negative log-likelihood, the variational bound's training loss (nats/step)."""
        return -self.log_prob(obs, action, next_obs, prev_action).mean()

    def bits(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        next_obs: torch.Tensor,
        prev_action: torch.Tensor,
    ) -> torch.Tensor:
        """``-log2 q`` per step: the bound on trajectory entropy in bits per step.

        Continuous actions have a density, not a probability, so this differential quantity can
        be negative once the predictor is sharper than a unit-width interval per dimension.
        """
        return -self.log_prob(obs, action, next_obs, prev_action) / LOG_2


class NumpyEntropyModel:
    """Single-sample inference for a :class:`TrajectoryEntropyModel` in NumPy.

    A per-step forward in torch costs about twice as much as in NumPy on a CPU, and the wrapper
    runs one every environment step. For a model on the CPU the arrays here are views of the torch
    parameters, so optimizer steps show up without copying; for other devices call
    :meth:`refresh` after each update.

    The single-step methods (:meth:`encode`, :meth:`log_prob`) allocate little more than their
    result: every layer writes into a buffer allocated once (in :meth:`refresh`), bias and ReLU
    are applied in place, and everything stays in the weights' dtype (float32). The latents
    and ``log q`` are bit for bit those of ``weight @ x + bias`` and the Gaussian density in
    float32 operations. The buffers make an instance unsafe to share between threads (a deep copy
    has its own).
    """

    def __init__(self, model: TrajectoryEntropyModel) -> None:
        self._model = model
        self._config = model.config
        self.refresh()

    def __getstate__(self) -> dict[str, object]:
        # The arrays are views of the parameters; a copy of them would be a frozen snapshot.
        return {"_model": self._model, "_config": self._config}

    def __setstate__(self, state: dict[str, object]) -> None:
        """Rebuild the views on the copied model (``copy.deepcopy``, pickle)."""
        self.__dict__.update(state)
        self.refresh()

    @property
    def shares_memory(self) -> bool:
        """Whether the arrays are views of the torch parameters (CPU models)."""
        return next(self._model.parameters()).device.type == "cpu"

    def refresh(self) -> None:
        """Take the model's current weights (needed only when not :attr:`shares_memory`).

        Also allocates the buffers of the single-step methods and their constants.
        """
        self._encoder = linear_layers(self._model.encoder)
        self._predictor = linear_layers(self._model.predictor)
        self._encoder_hidden = _hidden_buffers(self._encoder)
        self._predictor_hidden = _hidden_buffers(self._predictor)
        c = self._config
        dtype = self._predictor[-1][0].dtype
        self._dtype = self._encoder[0][0].dtype
        self._predictor_input = np.empty(self._predictor[0][0].shape[1], dtype)
        self._predictor_out = np.empty(self._predictor[-1][0].shape[0], dtype)
        a = c.action_dim
        self._mean, self._raw_log_std = self._predictor_out[:a], self._predictor_out[a:]
        self._neg_log_std, self._scaled = np.empty(a, dtype), np.empty(a, dtype)
        # squash_log_std's constants, negated, rounded to float32 as its float32 ops round them;
        # as arrays, since NumPy takes a scalar operand at twice the cost of an array.
        half_range = 0.5 * (c.log_std_max - c.log_std_min)
        self._neg_half_range = np.full(a, -half_range, dtype)
        self._neg_mid_log_std = np.full(a, -(c.log_std_min + half_range), dtype)
        self._log_norm = dtype.type(a * HALF_LOG_2PI)

    def encode(self, obs: np.ndarray) -> np.ndarray:
        """``z = e(s)`` of one flat float32 observation, as a new array (another dtype is cast)."""
        h = _hidden_forward(self._encoder_hidden, np.asarray(obs, self._dtype))
        weight, bias = self._encoder[-1]
        z = np.dot(weight, h)
        return np.add(z, bias, out=z)

    def log_prob(
        self, z: np.ndarray, action: np.ndarray, next_z: np.ndarray, prev_action: np.ndarray
    ) -> float:
        """``log q(a_t | z_t, z_{t+1}, a_{t-1})`` in nats for one step."""
        inputs = np.concatenate((z, next_z, prev_action), out=self._predictor_input)
        weight, bias = self._predictor[-1]
        h = _hidden_forward(self._predictor_hidden, inputs)
        out = np.dot(weight, h, out=self._predictor_out)
        np.add(out, bias, out=out)
        # -log_std of squash_log_std, (low + half_range) + half_range * tanh(raw), negated
        # exactly: -(low + half_range) + -half_range * tanh(raw), bit for bit.
        neg_log_std = np.tanh(self._raw_log_std, out=self._neg_log_std)
        np.multiply(neg_log_std, self._neg_half_range, out=neg_log_std)
        np.add(neg_log_std, self._neg_mid_log_std, out=neg_log_std)
        # (action - mean) * exp(-log_std)
        inv_std = np.exp(neg_log_std, out=self._scaled)
        scaled = np.multiply(np.subtract(action, self._mean), inv_std, out=inv_std)
        # -0.5 * scaled.dot(scaled) - log_std.sum() - a * HALF_LOG_2PI in float32 scalars. The
        # sum stays np.sum's (a dot product with ones would cost half, but adds in another order
        # and so moves the last bits, by more than 1e-6 of log q where log q is near zero).
        sum_neg_log_std = np.add.reduce(neg_log_std, 0)
        return float(-0.5 * scaled.dot(scaled) + sum_neg_log_std - self._log_norm)

    def encode_batch(self, obs: np.ndarray) -> np.ndarray:
        """``z = e(s)`` of a batch of flat float32 observations ``(B, obs_dim)``, one pass.

        Meant for the small batches of a vector step (one row per sub-environment); large
        batches are faster through the torch model, whose threads torch controls.
        """
        return mlp_forward_numpy_batch(self._encoder, obs)

    def log_prob_batch(
        self, z: np.ndarray, action: np.ndarray, next_z: np.ndarray, prev_action: np.ndarray
    ) -> np.ndarray:
        """``log q(a_t | z_t, z_{t+1}, a_{t-1})`` in nats for a batch, shape ``(B,)``, float64.

        Example:
            >>> import numpy as np
            >>> from terl_wrappers import EntropyModelConfig, TrajectoryEntropyModel
            >>> fast = NumpyEntropyModel(TrajectoryEntropyModel(EntropyModelConfig(3, 2)))
            >>> obs = np.random.default_rng(0).normal(size=(4, 3)).astype(np.float32)
            >>> z = fast.encode_batch(obs)
            >>> actions = np.zeros((4, 2), np.float32)
            >>> batch = fast.log_prob_batch(z[:3], actions[:3], z[1:], actions[:3])
            >>> single = [fast.log_prob(z[i], actions[i], z[i + 1], actions[i]) for i in range(3)]
            >>> bool(np.allclose(batch, single, rtol=1e-5, atol=1e-4))
            True
        """
        inputs = np.concatenate((z, next_z, prev_action), axis=1)
        out = mlp_forward_numpy_batch(self._predictor, inputs)
        a = self._config.action_dim
        mean, raw = out[:, :a], out[:, a:]
        log_std = squash_log_std(raw, self._config.log_std_min, self._config.log_std_max)
        scaled = (action - mean) * np.exp(-log_std)
        log_prob = -0.5 * np.einsum("ij,ij->i", scaled, scaled) - log_std.sum(axis=1)
        return log_prob.astype(np.float64) - a * HALF_LOG_2PI


_Hidden = list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def _hidden_buffers(layers: Sequence[tuple[np.ndarray, np.ndarray]]) -> _Hidden:
    """``(weight, bias, output buffer, zeros)`` of each hidden layer (all but the last)."""
    hidden = []
    for weight, bias in layers[:-1]:
        dtype = np.result_type(weight, bias)
        out = np.empty(weight.shape[0], dtype)
        hidden.append((weight, bias, out, np.zeros_like(out)))
    return hidden


def _hidden_forward(hidden: _Hidden, x: np.ndarray) -> np.ndarray:
    """One vector through ReLU layers, in place in their buffers; returns the last buffer.

    ``ReLU(weight @ x + bias)`` as :func:`~terl_wrappers.layers.mlp_forward_numpy` computes it,
    without allocating. ReLU takes the maximum with an array of zeros of the layer's size: with
    the Python ``0.0`` (or a broadcast zero) NumPy's call costs twice as much.
    """
    for weight, bias, out, zero in hidden:
        np.dot(weight, x, out=out)
        np.add(out, bias, out=out)
        x = np.maximum(out, zero, out=out)
    return x


@torch.no_grad()
def trajectory_log_q(
    model: TrajectoryEntropyModel,
    states: np.ndarray,
    actions: np.ndarray,
    lengths: Sequence[int],
) -> np.ndarray:
    """``log q`` of every scorable step of recorded episodes, in nats.

    Args:
        model: The entropy model.
        states: Flat states of all episodes, concatenated, shape ``(N, obs_dim)``.
        actions: The normalized actions taken in them, shape ``(N, action_dim)``.
        lengths: Steps per episode (summing to ``N``).

    Returns:
        ``log q(a_t | z_t, z_{t+1}, a_{t-1})`` for each step that has a recorded next state
        (all but the last of each episode, so none of a one-step episode), episodes
        concatenated; ``a_{-1}`` is zero.

    Raises:
        ValueError: If a length is negative or the lengths do not sum to ``N``.

    Example:
        >>> _ = torch.manual_seed(0)
        >>> model = TrajectoryEntropyModel(EntropyModelConfig(obs_dim=3, action_dim=2))
        >>> states, actions = np.zeros((6, 3)), np.zeros((6, 2))
        >>> trajectory_log_q(model, states, actions, [1, 5]).shape  # 0 + 4 scorable steps
        (4,)
    """
    device = next(model.parameters()).device
    obs, action, next_obs, prev = [], [], [], []
    start = 0
    for length in lengths:
        if length < 0:
            raise ValueError(f"episode lengths must be >= 0, got {length}")
        s = states[start : start + length]
        a = actions[start : start + length]
        scored = max(length - 1, 0)  # the steps with a next state
        obs.append(s[:scored])
        next_obs.append(s[1 : scored + 1])
        action.append(a[:scored])
        prev.append(np.concatenate([np.zeros_like(a[:1]), a[:-1]])[:scored])
        start += length
    if start != len(states):
        raise ValueError(f"episode lengths sum to {start}, but {len(states)} states were given")
    tensors = [
        torch.as_tensor(np.concatenate(x), dtype=torch.float32, device=device)
        for x in (obs, action, next_obs, prev)
    ]
    return model.log_prob(*tensors).cpu().numpy()
