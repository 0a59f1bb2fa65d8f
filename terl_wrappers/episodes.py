"""The raw and shaped returns of finished episodes, from any loop's ``info``.

TERL's wrappers report each finished episode in ``info["terl_episode"]`` (raw return, shaped
return, bits per step, length). Where that entry sits depends on the loop: a single env's
``info``; a vector env's ``infos`` with Gymnasium's ``_terl_episode`` mask (the vector wrapper,
every autoreset mode; or single-env wrappers inside a vector env in ``NEXT_STEP`` mode); or
``infos["final_info"]`` (single-env wrappers inside a vector env in ``SAME_STEP`` mode).
:func:`finished_episodes` reads all of them, so a CleanRL-style loop logs both returns with
one line:

    for episode in finished_episodes(infos):
        writer.add_scalar("charts/episodic_return", episode.raw_return, global_step)
        writer.add_scalar("charts/shaped_return", episode.shaped_return, global_step)

Example:
    >>> info = {"terl_episode": {"raw_return": 3.0, "shaped_return": 2.5,
    ...                          "bits_per_step": 7.1, "length": 10}}
    >>> finished_episodes(info)
    [TerlEpisode(raw_return=3.0, shaped_return=2.5, bits_per_step=7.1, length=10, env_index=0)]
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from terl_wrappers.scoring import EpisodeKey, InfoKey


@dataclass(frozen=True)
class TerlEpisode:
    """One finished episode as TERL's wrappers saw it.

    Attributes:
        raw_return: The env's own return (before TERL's bonus).
        shaped_return: The return the agent was trained on (raw plus ``alpha * log q``).
        bits_per_step: Mean ``-log2 q`` over the episode's scored steps.
        length: Steps in the episode.
        env_index: The sub-environment it came from (0 for a single env).
    """

    raw_return: float
    shaped_return: float
    bits_per_step: float
    length: int
    env_index: int = 0


def _episode(entry: Mapping[str, Any], row: int | None = None) -> TerlEpisode:
    """The episode in a single env's ``entry``, or in row ``row`` of a vector env's."""

    def field(key: EpisodeKey) -> Any:
        return entry[key] if row is None else entry[key][row]

    return TerlEpisode(
        raw_return=float(field(EpisodeKey.RAW_RETURN)),
        shaped_return=float(field(EpisodeKey.SHAPED_RETURN)),
        bits_per_step=float(field(EpisodeKey.BITS_PER_STEP)),
        length=int(field(EpisodeKey.LENGTH)),
        env_index=0 if row is None else row,
    )


def _episodes_in(info: Mapping[str, Any]) -> list[TerlEpisode]:
    entry = info.get(InfoKey.EPISODE)
    if not isinstance(entry, Mapping):
        return []
    missing = [key for key in EpisodeKey if key not in entry]
    if missing:
        raise ValueError(f"info['{InfoKey.EPISODE}'] lacks {', '.join(missing)}: not a TERL entry")
    if np.ndim(entry[EpisodeKey.RAW_RETURN]) == 0:  # a single env's info
        return [_episode(entry)]
    mask = info.get(f"_{InfoKey.EPISODE}", np.ones(len(entry[EpisodeKey.RAW_RETURN]), bool))
    return [_episode(entry, int(i)) for i in np.flatnonzero(np.asarray(mask))]


def finished_episodes(info: Mapping[str, Any]) -> list[TerlEpisode]:
    """The episodes that finished in this step, from a single env's or a vector env's info.

    Args:
        info: What ``step`` returned as ``info`` (single env) or ``infos`` (vector env).

    Returns:
        One :class:`TerlEpisode` per episode that ended in this step, in sub-environment order;
        empty if none did (or the env is not TERL-wrapped).

    Raises:
        TypeError: If ``info`` is not a mapping.
        ValueError: If ``info["terl_episode"]`` is not a TERL entry.
    """
    if not isinstance(info, Mapping):
        raise TypeError(f"info must be the dict that step() returned, got {type(info).__name__}")
    episodes = _episodes_in(info)
    final = info.get("final_info")
    if isinstance(final, Mapping):  # SAME_STEP: finished sub-envs' last infos, with masks
        episodes += _episodes_in(final)
    return sorted(episodes, key=lambda e: e.env_index)
