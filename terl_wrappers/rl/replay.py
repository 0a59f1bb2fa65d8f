"""Replay buffer of the SAC core, kept as torch tensors on the training device."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class Batch(NamedTuple):
    """A sampled batch. Actions are normalized to ``[-1, 1]``.

    ``prev_action`` is ``a_{t-1}`` (zeros at an episode's first step), which TERL's predictor
    reads; ``terminated`` is 1.0 only for true terminations, so time-limit ends bootstrap.

    Attributes:
        obs: States ``s_t``, ``(B, obs_dim)``.
        action: Actions ``a_t``, ``(B, action_dim)``.
        reward: Rewards ``r_t``, ``(B,)``.
        next_obs: Next states ``s_{t+1}``, ``(B, obs_dim)``.
        terminated: 1.0 where the episode terminated at ``s_{t+1}``, else 0.0, ``(B,)``.
        prev_action: Previous actions ``a_{t-1}``, ``(B, action_dim)``.
    """

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    prev_action: torch.Tensor


class ReplayBuffer:
    """A ring buffer of transitions ``(s, a, r, s', terminated, a_prev)``.

    Each transition also records its step within its episode, so that :meth:`action_windows`
    can return the actions that led up to it without crossing into another episode (LZ-SAC's
    action histories).

    Args:
        obs_dim: Size of the flat observation.
        action_dim: Size of the normalized action.
        capacity: Transitions kept; the oldest are overwritten.
        device: Where the tensors live and batches are sampled.
        seed: Seed of the sampling generator (its state is part of :meth:`state_dict`).

    Attributes:
        capacity: Transitions kept.
        device: Where the tensors live.
        size: Transitions stored now (at most ``capacity``).
        cursor: Index the next transition is written to.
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
            "episode_step": (),
        }
        # One row per transition, the fields side by side: storing a transition is one copy and
        # sampling a batch one gather; each field is a view of its columns.
        columns: dict[str, slice | int] = {}
        width = 0
        for name, shape in shapes.items():
            columns[name] = slice(width, width + shape[0]) if shape else width
            width += shape[0] if shape else 1
        self._columns = columns
        self._rows = torch.zeros((capacity, width), dtype=torch.float32, device=self.device)
        self._staging = np.zeros(width, dtype=np.float32)
        self._data = {name: self._rows[:, column] for name, column in columns.items()}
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
        episode_step: int,
    ) -> None:
        """Store one transition (NumPy inputs; one host-to-device copy).

        ``episode_step`` is ``t`` of ``(s_t, a_t, ...)``: 0 at the first step of an episode.
        """
        if episode_step < 0:
            raise ValueError(f"episode_step must be >= 0, got {episode_step}")
        row, columns = self._staging, self._columns
        row[columns["obs"]] = obs
        row[columns["action"]] = action
        row[columns["reward"]] = reward
        row[columns["next_obs"]] = next_obs
        row[columns["terminated"]] = terminated
        row[columns["prev_action"]] = prev_action
        row[columns["episode_step"]] = episode_step
        i = self.cursor
        self._rows[i] = torch.from_numpy(row)
        self.cursor = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """A batch drawn uniformly with replacement."""
        return self.gather(self.sample_indices(batch_size))

    def sample_indices(self, batch_size: int) -> torch.Tensor:
        """Slots of ``batch_size`` transitions drawn uniformly with replacement."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return torch.randint(
            0, self.size, (batch_size,), generator=self._generator, device=self.device
        )

    def gather(self, idx: torch.Tensor) -> Batch:
        """The transitions in slots ``idx``."""
        rows = self._rows.index_select(0, idx)
        return Batch(*(rows[:, self._columns[name]] for name in self._FIELDS))

    def action_windows(self, idx: torch.Tensor, length: int) -> tuple[np.ndarray, np.ndarray]:
        """The actions ``a_{t-length}, ..., a_t`` that end at each transition ``t`` in ``idx``.

        Args:
            idx: Slots of the transitions.
            length: History length ``L``; windows hold ``L + 1`` actions.

        Returns:
            ``(actions, valid)``: actions of shape ``(B, L + 1, action_dim)``, oldest first, on
            the CPU; ``valid[b]`` is how many of the ``L`` actions *before* ``a_t`` belong to
            ``a_t``'s episode and are still stored (the rest of the window, at its start, is
            padding that must be ignored). ``a_t`` itself is always valid.
        """
        if length < 1:
            raise ValueError(f"length must be positive, got {length}")
        idx_np = idx.cpu().numpy()
        back = np.arange(length, -1, -1)
        slots = (idx_np[:, None] - back[None, :]) % self.capacity
        actions = self._data["action"].index_select(
            0, torch.from_numpy(slots.reshape(-1)).to(self.device)
        )
        actions = actions.view(len(idx_np), length + 1, -1).cpu().numpy()
        steps = self._data["episode_step"].index_select(0, idx).cpu().numpy().astype(np.int64)
        # Slots older than the oldest stored transition were overwritten by newer ones.
        oldest = self.cursor if self.size == self.capacity else 0
        stored_before = (idx_np - oldest) % self.capacity
        valid = np.minimum(np.minimum(steps, stored_before), length)
        return actions, valid

    def state_dict(self) -> dict[str, object]:
        """The stored part of the buffer and the sampler's RNG state, for checkpoints."""
        return {
            "size": self.size,
            "cursor": self.cursor,
            "generator": self._generator.get_state(),
            **{name: t[: self.size].clone().cpu() for name, t in self._data.items()},
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore what :meth:`state_dict` returned."""
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(f"checkpoint holds {size} transitions, capacity is {self.capacity}")
        missing = sorted(set(self._data) - set(state))
        if missing:
            raise ValueError(f"the replay state has no {missing}: written by an older version?")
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
