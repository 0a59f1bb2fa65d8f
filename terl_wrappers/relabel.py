"""Recomputing TERL's bonus for stored transitions with the current model (relabeling).

The paper recomputes ``r*_t = r_t + alpha * log q(a_t | z_t, z_{t+1}, a_{t-1})`` at update time,
on the sampled batch, with the current encoder and predictor: the bonus stored when a transition
was collected came from an older model. Off-policy users who keep their own replay call a
wrapper's ``relabel_bonus`` (:meth:`TrajectoryEntropyWrapper.relabel_bonus
<terl_wrappers.TrajectoryEntropyWrapper.relabel_bonus>`, the vector wrapper's and the SB3
adapter's), which all end here.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from terl_wrappers.entropy_model import TrajectoryEntropyModel
from terl_wrappers.spaces import ActionNormalizer, ObservationFlattener


def relabel_bonus(
    model: TrajectoryEntropyModel,
    flatten: ObservationFlattener,
    normalize: ActionNormalizer,
    alpha: float,
    obs: Any,
    action: Any,
    next_obs: Any,
    prev_action: Any,
    *,
    episode_start: Any = None,
    normalized_actions: bool = False,
) -> np.ndarray:
    """``alpha * log q(a_t | e(s_t), e(s_{t+1}), a_{t-1})`` for a batch of ``B`` transitions.

    Args:
        model: The entropy model (``wrapper.model``); the batch runs through it in torch, on
            its device.
        flatten: How the wrapper flattens observations.
        normalize: How the wrapper maps actions onto ``[-1, 1]``.
        alpha: Weight of the bonus.
        obs: Observations ``s_t`` as the environment returns them, batched (``(B, *shape)``, or
            a dict of such arrays for Dict spaces).
        action: Actions ``a_t``, ``(B, *action_shape)``.
        next_obs: Observations ``s_{t+1}`` (the final observation of an episode, not the reset
            one), batched like ``obs``.
        prev_action: Actions ``a_{t-1}``, like ``action``; ignored where ``episode_start``. A
            non-finite previous action counts as zero, as during collection.
        episode_start: Optional boolean mask ``(B,)``: rows that are the first step of an episode
            get a zero previous action, as during collection.
        normalized_actions: Whether ``action`` and ``prev_action`` are already on ``[-1, 1]``
            (as Stable-Baselines3's replay buffers store Box actions) instead of in the action
            space's units.

    Returns:
        The bonus per row, float64 ``(B,)``; ``0.0`` where an input is not finite (such steps are
        not scored during collection either).

    Raises:
        ValueError: If the batch sizes or action sizes disagree.
    """
    actions = np.asarray(action, dtype=np.float32)
    batch_size = len(actions)
    if normalized_actions:
        a = actions.reshape(batch_size, -1)
        prev = np.asarray(prev_action, dtype=np.float32).reshape(batch_size, -1)
    else:
        a = normalize.batch(actions)
        prev = normalize.batch(prev_action)
    if a.shape[1] != normalize.dim or prev.shape != a.shape:
        raise ValueError(
            f"expected actions and previous actions of shape ({batch_size}, {normalize.dim}), "
            f"got {a.shape} and {prev.shape}"
        )
    if episode_start is not None:
        start = np.asarray(episode_start, dtype=bool).reshape(-1)
        if start.shape != (batch_size,):
            raise ValueError(f"episode_start must have shape ({batch_size},), got {start.shape}")
        prev = np.where(start[:, None], np.float32(0.0), prev)
    prev = np.where(np.isfinite(prev).all(axis=1, keepdims=True), prev, np.float32(0.0))
    flat = flatten.batch(obs, batch_size)
    next_flat = flatten.batch(next_obs, batch_size)
    ok = (
        np.isfinite(flat).all(axis=1)
        & np.isfinite(next_flat).all(axis=1)
        & np.isfinite(a).all(axis=1)
    )
    bonus = np.zeros(batch_size, dtype=np.float64)
    if ok.any():
        if not ok.all():
            flat, next_flat, a, prev = flat[ok], next_flat[ok], a[ok], prev[ok]
        device = next(model.parameters()).device
        with torch.no_grad():
            log_q = model.log_prob(
                *(
                    torch.from_numpy(np.ascontiguousarray(x)).to(device)
                    for x in (flat, a, next_flat, prev)
                )
            )
        bonus[ok] = alpha * log_q.cpu().numpy().astype(np.float64)
    return bonus
