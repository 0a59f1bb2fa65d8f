"""Online training of the entropy model from the transitions a wrapper sees."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from terl_wrappers.entropy_model import (
    LOG_2,
    EntropyModelConfig,
    NumpyEntropyModel,
    TrajectoryEntropyModel,
)
from terl_wrappers.io import atomic_torch_save, load_torch_file

CHECKPOINT_FORMAT = "terl-wrappers/entropy-model"
#: Version 2 added the bonus weight alpha and its dual ascent.
CHECKPOINT_VERSION = 2
#: Bounds of alpha under dual ascent (``target_bits``), as in ``sac_terl.py --autotune-alpha``.
ALPHA_BOUNDS = (1e-8, 1.0)


def validate_alpha(alpha: float) -> float:
    """``alpha`` as a float, or a clear error if it is no finite number >= 0."""
    if isinstance(alpha, bool) or not isinstance(alpha, int | float | np.floating | np.integer):
        raise TypeError(f"alpha must be a real number, got {type(alpha).__name__}")
    alpha = float(alpha)
    if not math.isfinite(alpha) or alpha < 0:
        raise ValueError(f"alpha must be finite and >= 0, got {alpha}")
    return alpha


@dataclass(frozen=True, kw_only=True)
class TrainingConfig:
    """How the entropy model and the bonus weight alpha learn online.

    Every field is checked when the config is made; ``device`` is kept as its string.

    Example:
        >>> from terl_wrappers.online_trainer import TrainingConfig
        >>> TrainingConfig(alpha=1e-4, learning_starts=500).train_every
        8
        >>> TrainingConfig(batch_size=0)
        Traceback (most recent call last):
        ...
        ValueError: batch_size must be a positive integer, got 0
    """

    alpha: float = 1e-5
    """Weight of the bonus ``alpha * log q``; the paper grid-searched it per task (1e-4 on
    walker-walk, 1e-5 elsewhere). ``0.0`` gives the raw reward while the model still trains.
    With ``target_bits``, the starting value, which must then be positive."""
    target_bits: float | None = None
    """Bits per step (``-log2 q`` of the sampled batches) for alpha to hold by dual ascent: after
    each update alpha grows while the bits exceed the target and shrinks while they are below,
    within :data:`ALPHA_BOUNDS`. ``None`` keeps alpha where it is set. Bits of continuous
    actions are differential: a sharp predictor gives negative values (e.g. -5 on a
    6-dimensional action)."""
    alpha_lr: float = 3e-4
    """Adam learning rate of ``log alpha`` under ``target_bits``."""
    learning_starts: int = 1_000
    """Transitions to collect before the first update."""
    train_every: int = 8
    """One round of updates every this many transitions. A vector wrapper counts vector steps
    (its trainer gets ``train_every * num_envs`` pooled transitions). Each update costs a few
    milliseconds on a CPU, so the default amortizes it to well under a millisecond a step."""
    gradient_steps: int = 1
    """Updates per round."""
    batch_size: int = 256
    """Transitions per gradient update."""
    learning_rate: float = 1e-4
    """Adam learning rate of the encoder and predictor (the paper's TERL lr)."""
    buffer_size: int = 100_000
    """Transitions kept for training; the oldest are overwritten."""
    device: str | torch.device = "cpu"
    """Torch device of the model's updates (kept as a string). Per-step scoring always runs on
    the CPU."""
    seed: int | None = None
    """Seeds the model's initialization and its replay sampling; the global torch RNG is left
    untouched."""

    def __post_init__(self) -> None:
        # Frozen: normalized values are written past the dataclass's __setattr__.
        object.__setattr__(self, "alpha", validate_alpha(self.alpha))
        for name in ("learning_rate", "alpha_lr"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        if self.target_bits is not None:
            if not math.isfinite(self.target_bits):
                raise ValueError(f"target_bits must be finite or None, got {self.target_bits}")
            if self.alpha <= 0:
                raise ValueError("target_bits needs a positive starting alpha")
        for name in ("batch_size", "buffer_size", "train_every", "gradient_steps"):
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not _is_int(self.learning_starts) or self.learning_starts < 0:
            raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts!r}")
        if self.seed is not None and (not _is_int(self.seed) or self.seed < 0):
            raise ValueError(f"seed must be None or an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "device", str(torch.device(self.device)))


@dataclass(frozen=True, kw_only=True)
class TerlConfig(TrainingConfig):
    """All settings of a TERL wrapper: the training of :class:`TrainingConfig`, the model's size
    and the observation keys the encoder reads.

    :class:`~terl_wrappers.TrajectoryEntropyWrapper`,
    :class:`~terl_wrappers.TrajectoryEntropyVectorWrapper` and
    :class:`~terl_wrappers.integrations.sb3.TerlVecEnvWrapper` take one (``config=``) and any of
    its fields by name, which replace the config's (:meth:`with_settings`).

    Example:
        >>> from terl_wrappers.online_trainer import TerlConfig
        >>> config = TerlConfig(alpha=1e-4, hidden_dim=64)
        >>> config.model_config(obs_dim=3, action_dim=1).hidden_dim
        64
        >>> TerlConfig.with_settings(config, learning_starts=500).learning_starts
        500
        >>> TerlConfig.with_settings(config, batchsize=64)
        Traceback (most recent call last):
        ...
        TypeError: unknown TERL setting 'batchsize'; the settings are the fields of TerlConfig: ...
    """

    latent_dim: int = EntropyModelConfig.latent_dim
    """Size of ``z = e(s)``; the default is :class:`~terl_wrappers.EntropyModelConfig`'s."""
    hidden_dim: int = EntropyModelConfig.hidden_dim
    """Width of the hidden layers of the encoder and the predictor."""
    log_std_bounds: tuple[float, float] = (
        EntropyModelConfig.log_std_min,
        EntropyModelConfig.log_std_max,
    )
    """Bounds of the predictor's log standard deviation; the upper bound on ``log q`` per action
    dimension is ``-log_std_bounds[0] - 0.92``."""
    observation_keys: tuple[str, ...] | None = None
    """For Dict observations, the keys the encoder reads, in this order (default: all)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if len(self.log_std_bounds) != 2:
            raise ValueError(f"log_std_bounds must be (low, high), got {self.log_std_bounds}")
        object.__setattr__(self, "log_std_bounds", tuple(float(b) for b in self.log_std_bounds))
        if self.observation_keys is not None:
            if isinstance(self.observation_keys, str):
                raise TypeError(
                    "observation_keys must be a sequence of keys, got the string "
                    f"{self.observation_keys!r}"
                )
            object.__setattr__(self, "observation_keys", tuple(self.observation_keys))
        self.model_config(obs_dim=1, action_dim=1)  # its checks, now rather than at first use

    @classmethod
    def with_settings(cls, config: TerlConfig | None = None, /, **settings: Any) -> TerlConfig:
        """``config`` (default: all defaults) with the fields named in ``settings`` replaced.

        Raises:
            TypeError: If ``config`` is no :class:`TerlConfig` or a setting's name is no field.
            ValueError: If a setting is out of range.
        """
        if config is not None and not isinstance(config, cls):
            raise TypeError(
                f"config must be a {cls.__name__} (settings such as alpha go by keyword), "
                f"got {type(config).__name__}"
            )
        names = [f.name for f in fields(cls)]
        unknown = [name for name in settings if name not in names]
        if unknown:
            raise TypeError(
                f"unknown TERL setting{'s' * (len(unknown) > 1)} "
                f"{', '.join(map(repr, unknown))}; the settings are the fields of "
                f"{cls.__name__}: {', '.join(names)}"
            )
        return cls(**settings) if config is None else replace(config, **settings)

    def model_config(self, obs_dim: int, action_dim: int) -> EntropyModelConfig:
        """The networks' shape for flat observations of ``obs_dim`` and actions of
        ``action_dim``."""
        low, high = self.log_std_bounds
        return EntropyModelConfig(
            obs_dim=obs_dim,
            action_dim=action_dim,
            latent_dim=self.latent_dim,
            hidden_dim=self.hidden_dim,
            log_std_min=low,
            log_std_max=high,
        )


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


class OnlineEntropyTrainer:
    """A :class:`TrajectoryEntropyModel`, its Adam optimizer, a ring buffer of transitions and
    the bonus weight alpha.

    Each transition is ``(s_t, a_t, s_{t+1}, a_{t-1})`` with flat float32 observations and
    normalized actions. The wrappers decide what is a valid transition; this class stores,
    samples and trains. An update whose loss or gradient is not finite (observations of
    absurd size, say) is skipped, so the weights stay finite.

    Args:
        model_config: Shape of the networks.
        training: How to train, with alpha, the device and the seed; see
            :class:`TrainingConfig`.

    Attributes:
        model_config: The networks' shape, as given.
        training: The training settings in use.
        device: The torch device of the model.
        model: The encoder and predictor being trained.
        optimizer: Adam over the model's parameters.
        fast: NumPy views of the model's weights for per-step scoring; refreshed after updates.
        num_updates: Gradient updates applied so far.
        num_skipped_updates: Updates skipped because their loss or gradient was not finite.
        last_loss: Loss (mean negative ``log q``, nats) of the last update; NaN before the first.
    """

    def __init__(
        self, model_config: EntropyModelConfig, training: TrainingConfig | None = None
    ) -> None:
        self.model_config = model_config
        self.training = training or TrainingConfig()
        self.device = torch.device(self.training.device)
        self._alpha = self.training.alpha
        self._log_alpha: torch.Tensor | None = None
        self._alpha_optimizer: torch.optim.Optimizer | None = None
        if self.training.target_bits is not None:
            low, high = ALPHA_BOUNDS
            start = math.log(min(max(self._alpha, low), high))
            self._log_alpha = torch.tensor(start, requires_grad=True)
            self._alpha_optimizer = torch.optim.Adam([self._log_alpha], lr=self.training.alpha_lr)
            self._alpha = math.exp(start)
        seed = self.training.seed
        with torch.random.fork_rng(devices=[]):
            if seed is not None:
                torch.manual_seed(seed)
            self.model = TrajectoryEntropyModel(model_config).to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=self.training.learning_rate)
        self.fast = NumpyEntropyModel(self.model)
        self._rng = np.random.default_rng(seed)

        capacity, obs_dim, act_dim = (
            self.training.buffer_size,
            model_config.obs_dim,
            model_config.action_dim,
        )
        self._obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self._next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self._action = np.zeros((capacity, act_dim), dtype=np.float32)
        self._prev_action = np.zeros((capacity, act_dim), dtype=np.float32)
        self._size = 0
        self._cursor = 0
        self._since_round = 0
        self.num_updates = 0
        self.num_skipped_updates = 0
        self.last_loss = math.nan

    @property
    def alpha(self) -> float:
        """Weight of the bonus; under ``target_bits`` it follows the dual ascent after updates."""
        return self._alpha

    @alpha.setter
    def alpha(self, value: float) -> None:
        value = validate_alpha(value)
        if self._log_alpha is not None:
            low, high = ALPHA_BOUNDS
            if not low <= value <= high:
                raise ValueError(f"under target_bits alpha must be in {ALPHA_BOUNDS}, got {value}")
            with torch.no_grad():
                self._log_alpha.fill_(math.log(value))
        self._alpha = value

    @property
    def target_bits(self) -> float | None:
        """The bits per step that alpha holds, or ``None`` for a fixed alpha."""
        return self.training.target_bits

    def __len__(self) -> int:
        return self._size

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        next_obs: np.ndarray,
        prev_action: np.ndarray,
    ) -> bool:
        """Store one transition; run a round of updates when one is due.

        Returns:
            Whether the model's weights changed.
        """
        i = self._cursor
        self._obs[i] = obs
        self._action[i] = action
        self._next_obs[i] = next_obs
        self._prev_action[i] = prev_action
        self._cursor = (i + 1) % self.training.buffer_size
        self._size = min(self._size + 1, self.training.buffer_size)
        self._since_round += 1
        return self._train_if_due()

    def add_batch(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        next_obs: np.ndarray,
        prev_action: np.ndarray,
    ) -> bool:
        """Store a batch of transitions (rows); run at most one round of updates when one is due.

        The vector wrappers call this once per vector step with the pooled transitions of all
        sub-environments; :attr:`TrainingConfig.train_every` still counts transitions.

        Returns:
            Whether the model's weights changed.
        """
        count = len(obs)
        if count == 0:
            return False
        capacity = self.training.buffer_size
        keep = min(count, capacity)
        idx = (self._cursor + np.arange(keep)) % capacity
        self._obs[idx] = obs[-keep:]
        self._action[idx] = action[-keep:]
        self._next_obs[idx] = next_obs[-keep:]
        self._prev_action[idx] = prev_action[-keep:]
        self._cursor = int((self._cursor + keep) % capacity)
        self._size = min(self._size + keep, capacity)
        self._since_round += count
        return self._train_if_due()

    def _train_if_due(self) -> bool:
        """A round of updates once ``learning_starts`` transitions are stored and ``train_every``
        more arrived since the last round."""
        if self._size < max(self.training.learning_starts, 1):
            return False
        if self._since_round < self.training.train_every:
            return False
        self._since_round = 0
        for _ in range(self.training.gradient_steps):
            self.update()
        return True

    def update(self) -> float:
        """One gradient step on the NLL of a sampled batch; returns the batch's loss (nats).

        The step is skipped (and counted in :attr:`num_skipped_updates`) when the loss or the
        gradient is not finite: one Adam step on an infinite gradient would poison the weights
        for good. Under ``target_bits`` alpha takes one dual step after each applied update.
        """
        if self._size == 0:
            raise RuntimeError("cannot update the entropy model before any transition is stored")
        idx = self._rng.integers(0, self._size, size=self.training.batch_size)
        batch = [
            torch.from_numpy(a[idx]).to(self.device)
            for a in (self._obs, self._action, self._next_obs, self._prev_action)
        ]
        loss = self.model.loss(*batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        loss_value = float(loss.detach())
        grads = [p.grad for p in self.model.parameters() if p.grad is not None]
        # The squared norm overflows to inf where Adam's second moment would.
        grad_norm = float(torch.nn.utils.get_total_norm(grads))
        if not (math.isfinite(loss_value) and math.isfinite(grad_norm)):
            self.optimizer.zero_grad(set_to_none=True)
            self.num_skipped_updates += 1
            return loss_value
        self.optimizer.step()
        if not self.fast.shares_memory:
            self.fast.refresh()
        self.num_updates += 1
        self.last_loss = loss_value
        if self._alpha_optimizer is not None:
            self._dual_step(loss_value / LOG_2)
        return self.last_loss

    def _dual_step(self, bits: float) -> None:
        """Dual ascent on ``log alpha``: the loss ``-log alpha * (bits - target)``."""
        assert self._log_alpha is not None and self._alpha_optimizer is not None
        gap = bits - float(self.training.target_bits)  # type: ignore[arg-type]
        self._log_alpha.grad = torch.tensor(-gap)
        self._alpha_optimizer.step()
        with torch.no_grad():
            low, high = ALPHA_BOUNDS
            self._log_alpha.clamp_(math.log(low), math.log(high))
        self._alpha = math.exp(float(self._log_alpha.detach()))

    def state_dict(self) -> dict[str, object]:
        """Model, optimizer and counters as plain values and tensors (no replay buffer)."""
        return {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "model_config": self.model_config.to_dict(),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "num_updates": self.num_updates,
            "alpha": self._alpha,
            "target_bits": self.training.target_bits,
            "alpha_optimizer": (
                None if self._alpha_optimizer is None else self._alpha_optimizer.state_dict()
            ),
        }

    def load_state_dict(self, state: dict[str, object], *, source: str = "checkpoint") -> None:
        """Restore what :meth:`state_dict` gave; the shapes must match this trainer's."""
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{source} is not a terl-wrappers entropy-model checkpoint")
        if state.get("version") != CHECKPOINT_VERSION:
            raise ValueError(
                f"{source} has checkpoint version {state.get('version')}, "
                f"this terl-wrappers reads version {CHECKPOINT_VERSION}"
            )
        saved = state["model_config"]
        current = self.model_config.to_dict()
        if saved != current:
            diff = ", ".join(
                f"{k}: saved {saved.get(k)!r} vs here {current[k]!r}"
                for k in current
                if saved.get(k) != current[k]
            )
            raise ValueError(
                f"{source} was made for other spaces or another model shape ({diff}); "
                "build the wrapper on the same environment and model settings to load it"
            )
        if state.get("target_bits") != self.training.target_bits:
            raise ValueError(
                f"{source} was saved with target_bits={state.get('target_bits')!r}, this "
                f"wrapper has target_bits={self.training.target_bits!r}"
            )
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.num_updates = int(state["num_updates"])
        if self._alpha_optimizer is not None:  # a learned alpha is state; a fixed one is a setting
            self._alpha_optimizer.load_state_dict(state["alpha_optimizer"])
            self.alpha = float(state["alpha"])
        self.fast.refresh()

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write model and optimizer to ``path`` atomically."""
        return atomic_torch_save(self.state_dict(), path)

    def load(self, path: str | os.PathLike[str]) -> None:
        """Read a file written by :meth:`save` (for the same spaces and model shape)."""
        self.load_state_dict(
            load_torch_file(path, what="entropy-model checkpoint"), source=str(path)
        )
