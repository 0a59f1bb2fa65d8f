"""Online training of the entropy model from the transitions a wrapper sees."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from terl_wrappers.dual_ascent import (
    ALPHA_BOUNDS,
    TARGET_BITS_LIMIT,
    AlphaDualAscent,
    alpha_bounds_text,
    alpha_within_bounds,
    target_bits_within_limit,
)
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
#: Largest seed: ``torch.manual_seed`` takes at most a 64-bit unsigned integer.
MAX_SEED = 2**64 - 1


def real_number(name: str, value: object) -> float:
    """``value`` as a Python float, or a TypeError naming the setting ``name``.

    Python and NumPy ints and floats are real numbers; ``bool`` and strings are not.

    Example:
        >>> real_number("learning_rate", np.float32(0.5))
        0.5
        >>> real_number("learning_rate", "1e-3")
        Traceback (most recent call last):
        ...
        TypeError: learning_rate must be a real number (a Python or NumPy int or float), got ...
    """
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(
            f"{name} must be a real number (a Python or NumPy int or float), got "
            f"{type(value).__name__} {value!r}"
        )
    return float(value)


def validate_alpha(alpha: float) -> float:
    """``alpha`` as a float, or a clear error if it is no finite number >= 0."""
    alpha = real_number("alpha", alpha)
    if not math.isfinite(alpha) or alpha < 0:
        raise ValueError(f"alpha must be finite and >= 0, got {alpha}")
    return alpha


def _integer(name: str, value: object, minimum: int) -> int:
    """``value`` as a Python int >= ``minimum``, or a ValueError naming the setting ``name``."""
    if not _is_int(value) or value < minimum:  # type: ignore[operator]
        wanted = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
        hint = "; pass an int, not a bool" if isinstance(value, bool) else ""
        raise ValueError(f"{name} must be {wanted}, got {value!r}{hint}")
    return int(value)  # type: ignore[call-overload]


def _checked_device(device: object) -> str:
    """``device`` as torch's string, or an error if torch does not know it or this machine
    lacks it (found now, not at the first update)."""
    try:
        parsed = torch.device(device)  # type: ignore[call-overload]
    except (RuntimeError, TypeError) as err:
        raise ValueError(
            f"device must be a torch device such as 'cpu' or 'cuda', got {device!r} ({err})"
        ) from None
    if parsed.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ValueError(
                f"device={device!r} needs CUDA, which this machine's torch lacks "
                "(torch.cuda.is_available() is False); use device='cpu'"
            )
        if parsed.index is not None and parsed.index >= count:
            raise ValueError(
                f"device={device!r}: this machine has {count} CUDA device(s), cuda:0 to "
                f"cuda:{count - 1}; pick one of them"
            )
    elif parsed.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(
            f"device={device!r} needs Apple's MPS, which this machine lacks; use device='cpu'"
        )
    return str(parsed)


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
    With ``target_bits``, the starting value, which must then be in :data:`ALPHA_BOUNDS`."""
    target_bits: float | None = None
    """Bits per step (``-log2 q`` of the sampled batches) for alpha to hold by dual ascent: after
    each update alpha grows while the bits exceed the target and shrinks while they are below,
    within :data:`ALPHA_BOUNDS`. ``None`` keeps alpha where it is set. Bits of continuous
    actions are differential: a sharp predictor gives negative values (e.g. -5 on a
    6-dimensional action). It must be finite with ``|target_bits| <= 1e6``
    (:data:`TARGET_BITS_LIMIT`): no action costs anywhere near that, and larger gaps break the
    float32 dual step."""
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
    """Torch device of the model's updates (kept as a string); it must exist on this machine.
    Per-step scoring always runs on the CPU."""
    seed: int | None = None
    """Seeds the model's initialization and its replay sampling; the global torch RNG is left
    untouched. At most ``2**64 - 1`` (:data:`MAX_SEED`), as ``torch.manual_seed`` takes."""
    bonus_before_first_update: bool = False
    """Pay the bonus from the first step. By default none is paid until the model's first update
    (``learning_starts`` transitions): an untrained predictor scores any action at 50-90 bits
    per step, and its ``log q`` would only add noise to the agent's first rewards. ``log q`` and
    the bits are measured either way."""

    def __post_init__(self) -> None:
        # Frozen: normalized values are written past the dataclass's __setattr__. They become
        # plain Python values (NumPy scalars too), as a checkpoint must hold them.
        object.__setattr__(self, "alpha", validate_alpha(self.alpha))
        if not isinstance(self.bonus_before_first_update, bool | np.bool_):
            raise TypeError(
                "bonus_before_first_update must be True or False, got "
                f"{self.bonus_before_first_update!r}"
            )
        object.__setattr__(self, "bonus_before_first_update", bool(self.bonus_before_first_update))
        for name in ("learning_rate", "alpha_lr"):
            value = real_number(name, getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
            object.__setattr__(self, name, value)
        if self.target_bits is not None:
            bits = real_number("target_bits", self.target_bits)
            if not target_bits_within_limit(bits):
                raise ValueError(
                    f"target_bits must be None or a finite number of bits per step with "
                    f"|target_bits| <= {TARGET_BITS_LIMIT:g} (TARGET_BITS_LIMIT), got {bits}"
                )
            object.__setattr__(self, "target_bits", bits)
            if self.alpha <= 0:
                raise ValueError("target_bits needs a positive starting alpha")
            if not alpha_within_bounds(self.alpha):
                raise ValueError(
                    f"under target_bits the starting alpha must be in {alpha_bounds_text()}, "
                    f"where dual ascent keeps alpha; got alpha={self.alpha}: pass a starting "
                    "alpha in that range, or target_bits=None for a fixed alpha"
                )
        for name in ("batch_size", "buffer_size", "train_every", "gradient_steps"):
            object.__setattr__(self, name, _integer(name, getattr(self, name), 1))
        object.__setattr__(
            self, "learning_starts", _integer("learning_starts", self.learning_starts, 0)
        )
        if self.seed is not None:
            if not _is_int(self.seed) or not 0 <= self.seed <= MAX_SEED:
                raise ValueError(
                    f"seed must be None or an integer in [0, 2**64 - 1] (torch.manual_seed's "
                    f"range), got {self.seed!r}"
                )
            object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "device", _checked_device(self.device))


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
    action_bounds: tuple[Any, Any] | None = None
    """``(low, high)`` that actions are scored within, scalars or one value per action entry
    (default: the action space's). Needed when the action space has infinite bounds (the
    wrapper refuses such a space otherwise): scoring an unbounded Gaussian sample says nothing
    about the action the env performs."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.action_bounds is not None:
            bounds = self.action_bounds
            if isinstance(bounds, str) or not isinstance(bounds, Iterable):
                raise TypeError(f"action_bounds must be (low, high), got {bounds!r}")
            bounds = tuple(bounds)
            if len(bounds) != 2:
                raise ValueError(f"action_bounds must be (low, high), got {self.action_bounds!r}")
            low, high = (np.asarray(b, dtype=np.float64) for b in bounds)
            if not (np.isfinite(low).all() and np.isfinite(high).all()):
                raise ValueError(f"action_bounds must be finite, got {self.action_bounds!r}")
            if np.broadcast(low, high).ndim > 1 or not (low < high).all():
                raise ValueError(
                    "action_bounds must be scalars or flat sequences with low < high, got "
                    f"{self.action_bounds!r}"
                )
            # Plain values, as RecordConstructorArgs and a rebuilt wrapper take them.
            plain = tuple(float(b) if b.ndim == 0 else tuple(b.tolist()) for b in (low, high))
            object.__setattr__(self, "action_bounds", plain)
        for name in ("latent_dim", "hidden_dim"):
            object.__setattr__(self, name, _integer(name, getattr(self, name), 1))
        bounds = self.log_std_bounds
        if not isinstance(bounds, str) and isinstance(bounds, Iterable):
            bounds = tuple(bounds)
        if not isinstance(bounds, tuple) or len(bounds) != 2:
            raise ValueError(f"log_std_bounds must be (low, high), got {self.log_std_bounds!r}")
        object.__setattr__(
            self, "log_std_bounds", tuple(real_number("each of log_std_bounds", b) for b in bounds)
        )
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


def _set_learning_rate(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr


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
        numpy_model: The model in NumPy (:class:`~terl_wrappers.NumpyEntropyModel`), for
            per-step scoring: views of its weights on the CPU, refreshed after updates.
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
        self._alpha_dual: AlphaDualAscent | None = None
        if self.training.target_bits is not None:
            low, high = ALPHA_BOUNDS
            start = math.log(min(max(self._alpha, low), high))
            log_alpha = torch.tensor(start, requires_grad=True)
            self._alpha_dual = AlphaDualAscent(
                log_alpha,
                torch.optim.Adam([log_alpha], lr=self.training.alpha_lr),
                self.training.target_bits,
            )
            self._alpha = math.exp(start)
        seed = self.training.seed
        with torch.random.fork_rng(devices=[]):
            if seed is not None:
                torch.manual_seed(seed)
            self.model = TrajectoryEntropyModel(model_config).to(self.device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=self.training.learning_rate)
        self.numpy_model = NumpyEntropyModel(self.model)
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
        if self._alpha_dual is not None:
            if not alpha_within_bounds(value):
                raise ValueError(
                    f"under target_bits alpha must be in {alpha_bounds_text()}, got {value}; "
                    "set an alpha in that range (dual ascent keeps it there)"
                )
            self._alpha_dual.set_alpha(value)
        self._alpha = value

    @property
    def target_bits(self) -> float | None:
        """The bits per step that alpha holds, or ``None`` for a fixed alpha."""
        return self.training.target_bits

    @property
    def bonus_on(self) -> bool:
        """Whether the wrappers pay the bonus now: after the first update (or always, with
        ``bonus_before_first_update``)."""
        return self.num_updates > 0 or self.training.bonus_before_first_update

    @property
    def bonus_weight(self) -> float:
        """The weight the bonus is paid with now: ``alpha``, or 0.0 before the first update."""
        return self._alpha if self.bonus_on else 0.0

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
        if not self.numpy_model.shares_memory:
            self.numpy_model.refresh()
        self.num_updates += 1
        self.last_loss = loss_value
        if self._alpha_dual is not None:  # dual ascent on the batch's bits
            self._alpha_dual.step(loss_value / LOG_2)
            self._alpha = math.exp(float(self._alpha_dual.log_alpha.detach()))
        return self.last_loss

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
                None if self._alpha_dual is None else self._alpha_dual.optimizer.state_dict()
            ),
        }

    def load_state_dict(self, state: dict[str, object], *, source: str = "checkpoint") -> None:
        """Restore what :meth:`state_dict` gave; the shapes must match this trainer's.

        The optimizers' moments and step counts come from ``state``; their learning rates stay
        this trainer's (``training.learning_rate`` and ``training.alpha_lr``), so the settings
        given to the wrapper win over the saved ones.
        """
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
        # load_state_dict restores the saved param groups' learning rates: the config's win.
        _set_learning_rate(self.optimizer, self.training.learning_rate)
        self.num_updates = int(state["num_updates"])
        if self._alpha_dual is not None:  # a learned alpha is state; a fixed one is a setting
            self._alpha_dual.optimizer.load_state_dict(state["alpha_optimizer"])
            _set_learning_rate(self._alpha_dual.optimizer, self.training.alpha_lr)
            self.alpha = float(state["alpha"])
        self.numpy_model.refresh()

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write model and optimizer to ``path`` atomically."""
        return atomic_torch_save(self.state_dict(), path)

    def load(self, path: str | os.PathLike[str]) -> None:
        """Read a file written by :meth:`save` (for the same spaces and model shape); the
        learning rates stay this trainer's (see :meth:`load_state_dict`)."""
        self.load_state_dict(
            load_torch_file(path, what="entropy-model checkpoint"), source=str(path)
        )
