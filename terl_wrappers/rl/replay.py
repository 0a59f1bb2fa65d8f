"""Replay buffer of the SAC core, kept as torch tensors on the training device."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class Batch(NamedTuple):
    """A sampled batch. Actions are normalized to ``[-1, 1]``.

    ``prev_action`` is ``a_{t-1}`` (zeros at an episode's first step), which TERL's predictor
    reads; ``terminated`` is 1.0 only for true terminations, so time-limit ends bootstrap.
    """

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    prev_action: torch.Tensor


class ReplayBuffer:
    """A ring buffer of transitions ``(s, a, r, s', terminated, a_prev)``.

    Args:
        obs_dim: Size of the flat observation.
        action_dim: Size of the normalized action.
        capacity: Transitions kept; the oldest are overwritten.
        device: Where the tensors live and batches are sampled.
        seed: Seed of the sampling generator (its state is part of :meth:`state_dict`).
    """

    _FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "prev_action")

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        capacity: int,
        device: str | torch.device = "cpu",
        seed: int = 0,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be positive, got {capacity}")
        self.capacity = capacity
        self.device = torch.device(device)
        shapes = {
            "obs": (obs_dim,),
            "action": (action_dim,),
            "reward": (),
            "next_obs": (obs_dim,),
            "terminated": (),
            "prev_action": (action_dim,),
        }
        self._data = {
            name: torch.zeros((capacity, *shape), dtype=torch.float32, device=self.device)
            for name, shape in shapes.items()
        }
        self._generator = torch.Generator(device=self.device)
        self._generator.manual_seed(seed)
        self.size = 0
        self.cursor = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        prev_action: np.ndarray,
    ) -> None:
        """Store one transition (NumPy inputs; one host-to-device copy per field)."""
        i = self.cursor
        d = self._data
        d["obs"][i] = torch.from_numpy(obs)
        d["action"][i] = torch.from_numpy(action)
        d["reward"][i] = float(reward)
        d["next_obs"][i] = torch.from_numpy(next_obs)
        d["terminated"][i] = float(terminated)
        d["prev_action"][i] = torch.from_numpy(prev_action)
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """A batch drawn uniformly with replacement."""
        idx = torch.randint(
            0, self.size, (batch_size,), generator=self._generator, device=self.device
        )
        return Batch(*(self._data[name].index_select(0, idx) for name in self._FIELDS))

    def state_dict(self) -> dict[str, object]:
        """The stored part of the buffer and the sampler's RNG state, for checkpoints."""
        return {
            "size": self.size,
            "cursor": self.cursor,
            "generator": self._generator.get_state(),
            **{name: t[: self.size].cpu() for name, t in self._data.items()},
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore what :meth:`state_dict` returned."""
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"checkpoint holds {size} transitions, capacity is {self.capacity}")
        for name, tensor in self._data.items():
            saved = state[name]
            if saved.shape[1:] != tensor.shape[1:]:
                raise ValueError(
                    f"replay field {name!r} has shape {tuple(saved.shape[1:])} in the "
                    f"checkpoint and {tuple(tensor.shape[1:])} here"
                )
            tensor[:size] = saved.to(self.device)
        self.size, self.cursor = size, int(state["cursor"])
        self._generator.set_state(state["generator"])
