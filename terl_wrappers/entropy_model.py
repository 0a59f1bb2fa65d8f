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

from terl_wrappers import step_kernels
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

    The single-step methods (:meth:`encode`, :meth:`log_prob`) are one compiled call each
    (:mod:`terl_wrappers.step_kernels`) into buffers allocated once (in :meth:`refresh`), in the
    weights' dtype (float32). The latents are those of ``ReLU(weight @ x + bias)`` in NumPy; ``log
    q`` matches the Gaussian density in float32 NumPy operations to its last bits (``tanh`` and
    ``exp`` round differently). The buffers make an instance unsafe to share between threads (a
    deep copy has its own).

    Example:
        >>> import numpy as np
        >>> from terl_wrappers import EntropyModelConfig, TrajectoryEntropyModel
        >>> fast = NumpyEntropyModel(TrajectoryEntropyModel(EntropyModelConfig(3, 2)))
        >>> z = fast.encode(np.zeros(3, np.float32))
        >>> z.shape, z.dtype
        ((30,), dtype('float32'))
        >>> a = np.zeros(2, np.float32)
        >>> isinstance(fast.log_prob(z, a, z, a), float)
        True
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
        c = self._config
        dtype = self._dtype = self._encoder[0][0].dtype
        self._encoder_weights, self._encoder_biases = _weights_and_biases(self._encoder)
        self._predictor_weights, self._predictor_biases = _weights_and_biases(self._predictor)
        # One buffer per hidden layer, shared by the two networks (they run one after the other).
        self._hidden = tuple(np.empty(c.hidden_dim, dtype) for _ in range(c.num_layers - 1))
        a = c.action_dim
        self._scratch = np.empty(2 * c.latent_dim + 5 * a, dtype)
        # squash_log_std's constants, negated, rounded to the weights' dtype as its ops round them.
        half_range = 0.5 * (c.log_std_max - c.log_std_min)
        neg_mid = -(c.log_std_min + half_range)
        constants = [*[-half_range] * a, *[neg_mid] * a, -0.5, a * HALF_LOG_2PI]
        self._density_constants = np.array(constants, dtype)

    def encode(self, obs: np.ndarray) -> np.ndarray:
        """``z = e(s)`` of one flat observation, as a new array (another dtype is cast)."""
        return step_kernels.encode(
            self._encoder_weights,
            self._encoder_biases,
            self._hidden,
            np.ascontiguousarray(obs, self._dtype),  # np.dot's BLAS path needs contiguity
            np.empty(self._config.latent_dim, self._dtype),
        )

    def log_prob(
        self, z: np.ndarray, action: np.ndarray, next_z: np.ndarray, prev_action: np.ndarray
    ) -> float:
        """``log q(a_t | z_t, z_{t+1}, a_{t-1})`` in nats for one step."""
        dtype = self._dtype
        return float(
            step_kernels.log_prob(
                self._predictor_weights,
                self._predictor_biases,
                self._hidden,
                self._scratch,
                self._density_constants,
                np.asarray(z, dtype),
                np.asarray(action, dtype),
                np.asarray(next_z, dtype),
                np.asarray(prev_action, dtype),
            )
        )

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


def _weights_and_biases(
    layers: Sequence[tuple[np.ndarray, np.ndarray]],
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """The weights and the biases of one network's layers, as the kernels take them."""
    return tuple(weight for weight, _ in layers), tuple(bias for _, bias in layers)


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
