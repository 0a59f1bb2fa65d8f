"""What ``terl evaluate`` can perturb: each perturbation's wrapper, identity level and grids.

A perturbation is one wrapper of :mod:`terl_wrappers.wrappers.perturbations` driven by one
number, its *level* (the robustness CSV's ``level`` column):

| name | the env at level ``x`` | identity |
| --- | --- | --- |
| ``mass`` | ``MassScale(env, x)`` | 1 |
| ``friction`` | ``FrictionScale(env, x)`` | 1 |
| ``actuator_strength`` | ``ActuatorStrength(env, x)`` | 1 |
| ``gravity_scale`` | ``GravityScale(env, x)`` | 1 |
| ``push`` | ``RandomPush(env, relative_force=x, probability=0.02, duration=5)`` | 0 |
| ``action_noise`` | ``ActionNoise(env, x)`` | 0 |
| ``delay`` | ``ActionDelay(env, steps=int(x))`` | 0 |
| ``dropped_actions`` | ``DroppedActions(env, x)`` (whole actions, 1 step each) | 0 |
| ``stuck_actions`` | ``StuckActions(env, x)`` (whole actions, 1 step each) | 0 |
| ``obs_noise`` | ``ObservationNoise(env, x)`` | 0 |
| ``dropped_obs`` | ``DroppedObservations(env, x)`` (each entry zeroed, 1 step each) | 0 |

The identity level is where the perturbation changes nothing: the plots and tables put the
unperturbed episodes there. The random wrappers (pushes, noises, drops, sticks) draw from their
own generator, which ``reset(seed=...)`` reseeds: an evaluation resets every episode with its
own seed, so every episode is reproducible on its own.

Two named grids (:data:`GRIDS`) give each perturbation its levels: ``paper``, the paper's three
perturbations at its levels (:data:`PAPER_GRIDS`), and ``stress``, every perturbation at an
easy, a medium and a hard level (:data:`STRESS_LEVELS`), as in the Real-World RL suite
(Dulac-Arnold et al., 2020), chosen where an archived SAC walker policy loses about 10%, 30% and
50% of its return (``docs/perturbations/index.md`` has the measurements).

Example:
    >>> PERTURBATIONS["push"].identity, PERTURBATIONS["mass"].identity
    (0.0, 1.0)
    >>> STRESS_GRIDS["mass"]
    (1.3, 1.5, 1.8)
    >>> PERTURBATIONS["delay"].check(2.5)
    Traceback (most recent call last):
    ...
    ValueError: delay level 2.5 must be a whole number of control steps >= 0
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import gymnasium as gym

#: Pushes of the ``push`` perturbation start with this probability per control step.
PUSH_PROBABILITY = 0.02
#: Control steps a push of the ``push`` perturbation lasts.
PUSH_DURATION = 5

Builder = Callable[["gym.Env[Any, Any]", float, "int | None"], "gym.Env[Any, Any]"]


@dataclass(frozen=True)
class Perturbation:
    """One perturbation ``terl evaluate`` can apply, at one level.

    Attributes:
        name: The CSV's ``perturbation`` value.
        identity: The level at which nothing is perturbed.
        definition: The wrapper at level ``x``, in words (recorded beside a results CSV, so that
            rows of another definition do not mix with the new ones).
        label: The level's axis label.
        title: Short title (a figure's panel).
        section: What it is, for a sentence ("performance kept under ...").
        symbol: The level's symbol in a table's first column.
        minimum: The smallest level allowed.
        minimum_allowed: Whether ``minimum`` itself is allowed (else only levels above it).
        maximum: The largest level allowed (``None``: no bound).
        whole: Whether a level must be a whole number.
        level_format: Format of a level in a table.
        build: ``build(env, level, seed)`` -> the env under the perturbation; ``seed`` seeds a
            random wrapper's own generator until a reset reseeds it.
    """

    name: str
    identity: float
    definition: str
    label: str
    title: str
    section: str
    symbol: str
    minimum: float
    minimum_allowed: bool
    build: Builder
    maximum: float | None = None
    whole: bool = False
    level_format: str = ".2f"

    def check(self, level: Any) -> float:
        """The level as a float.

        Raises:
            ValueError: If it is not a finite number in this perturbation's range.
        """
        if isinstance(level, bool):
            raise ValueError(f"{self.name} level {level!r} must be a number, not a bool")
        try:  # NumPy numbers, and text that is a number, as float() reads them
            level = float(level)
        except (TypeError, ValueError):
            raise ValueError(f"{self.name} level {level!r} must be a number") from None
        if self.whole:
            if not (math.isfinite(level) and level.is_integer() and level >= self.minimum):
                raise ValueError(
                    f"{self.name} level {level:g} must be a whole number of control steps "
                    f">= {self.minimum:g}"
                )
            return level
        low_ok = level >= self.minimum if self.minimum_allowed else level > self.minimum
        if self.maximum is not None:
            if not (math.isfinite(level) and low_ok and level <= self.maximum):
                raise ValueError(
                    f"{self.name} level {level} must be in [{self.minimum:g}, {self.maximum:g}]"
                )
            return level
        if not (math.isfinite(level) and low_ok):
            bound = f"{'>=' if self.minimum_allowed else '>'} {self.minimum:g}"
            raise ValueError(f"{self.name} level {level} must be finite and {bound}")
        return level

    def wrap(
        self, env: gym.Env[Any, Any], level: float, seed: int | None = None
    ) -> gym.Env[Any, Any]:
        """``env`` under this perturbation at ``level`` (checked first)."""
        return self.build(env, self.check(level), seed)

    def format_level(self, level: float) -> str:
        """A level as a table shows it (``0.50``; ``3`` for a delay)."""
        return format(level, self.level_format)


# ------------------------------------------------------------------------------------ builders
# Module-level functions, not lambdas: a registry entry stays picklable and readable in a trace.
def _mass(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import MassScale

    return MassScale(env, level)


def _friction(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import FrictionScale

    return FrictionScale(env, level)


def _actuator_strength(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import ActuatorStrength

    return ActuatorStrength(env, level)


def _gravity(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import GravityScale

    return GravityScale(env, level)


def _push(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import RandomPush

    return RandomPush(
        env,
        relative_force=level,
        probability=PUSH_PROBABILITY,
        duration=PUSH_DURATION,
        seed=seed,
    )


def _action_noise(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import ActionNoise

    return ActionNoise(env, level, seed=seed)


def _delay(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import ActionDelay

    return ActionDelay(env, steps=int(level))


def _dropped_actions(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import DroppedActions

    return DroppedActions(env, level, seed=seed)


def _stuck_actions(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import StuckActions

    return StuckActions(env, level, seed=seed)


def _obs_noise(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import ObservationNoise

    return ObservationNoise(env, level, seed=seed)


def _dropped_obs(env: gym.Env[Any, Any], level: float, seed: int | None) -> gym.Env[Any, Any]:
    from terl_wrappers.wrappers.perturbations import DroppedObservations

    return DroppedObservations(env, level, seed=seed)


def _registry(entries: Iterable[Perturbation]) -> dict[str, Perturbation]:
    return {entry.name: entry for entry in entries}


_SCALE = {"minimum": 0.0, "minimum_allowed": False}
_AMOUNT = {"minimum": 0.0, "minimum_allowed": True}
_PROBABILITY = {"minimum": 0.0, "minimum_allowed": True, "maximum": 1.0}

PERTURBATIONS: dict[str, Perturbation] = _registry(
    [
        Perturbation(
            "mass",
            1.0,
            "MassScale(env, scale=level)",
            "Body mass scale",
            "Body mass scale",
            "mass change",
            "s",
            build=_mass,
            **_SCALE,
        ),
        Perturbation(
            "friction",
            1.0,
            "FrictionScale(env, scale=level)",
            "Contact friction scale",
            "Friction scale",
            "friction change",
            "s",
            build=_friction,
            **_SCALE,
        ),
        Perturbation(
            "actuator_strength",
            1.0,
            "ActuatorStrength(env, scale=level)",
            "Actuator strength scale",
            "Actuator strength",
            "weaker or stronger actuators",
            "s",
            build=_actuator_strength,
            **_SCALE,
        ),
        Perturbation(
            "gravity_scale",
            1.0,
            "GravityScale(env, scale=level)",
            "Gravity scale",
            "Gravity scale",
            "gravity change",
            "s",
            build=_gravity,
            **_AMOUNT,
        ),
        Perturbation(
            "push",
            0.0,
            f"RandomPush(env, relative_force=level, probability={PUSH_PROBABILITY}, "
            f"duration={PUSH_DURATION}, seed=reset seed)",
            f"Push force / robot weight ({PUSH_DURATION} steps, p={PUSH_PROBABILITY} per step)",
            "Random pushes",
            "random pushes",
            "F",
            build=_push,
            **_AMOUNT,
        ),
        Perturbation(
            "action_noise",
            0.0,
            "ActionNoise(env, sigma=level, seed=reset seed)",
            "Action noise σ (relative to half the range)",
            "Action noise σ",
            "action noise",
            "σ",
            build=_action_noise,
            **_AMOUNT,
        ),
        Perturbation(
            "delay",
            0.0,
            "ActionDelay(env, steps=int(level))",
            "Action delay (control steps)",
            "Action delay",
            "action delay",
            "steps",
            build=_delay,
            whole=True,
            level_format=".0f",
            **_AMOUNT,
        ),
        Perturbation(
            "dropped_actions",
            0.0,
            "DroppedActions(env, probability=level, seed=reset seed)",
            "Probability per step that the action is dropped (zeros)",
            "Dropped actions",
            "dropped actions",
            "p",
            build=_dropped_actions,
            **_PROBABILITY,
        ),
        Perturbation(
            "stuck_actions",
            0.0,
            "StuckActions(env, probability=level, seed=reset seed)",
            "Probability per step that the previous action is repeated",
            "Stuck actions",
            "stuck actions",
            "p",
            build=_stuck_actions,
            **_PROBABILITY,
        ),
        Perturbation(
            "obs_noise",
            0.0,
            "ObservationNoise(env, sigma=level, seed=reset seed)",
            "Observation noise σ",
            "Observation noise σ",
            "observation noise",
            "σ",
            build=_obs_noise,
            **_AMOUNT,
        ),
        Perturbation(
            "dropped_obs",
            0.0,
            "DroppedObservations(env, probability=level, seed=reset seed)",
            "Probability per step and entry that an observation entry is zeroed",
            "Dropped observations",
            "dropped observations",
            "p",
            build=_dropped_obs,
            **_PROBABILITY,
        ),
    ]
)
"""Perturbation name -> its wrapper, identity level and range, in the order tables show them."""

#: The level at which each perturbation is no perturbation (where the baseline is plotted).
IDENTITY_LEVELS: dict[str, float] = {name: p.identity for name, p in PERTURBATIONS.items()}

MASS_SCALES: tuple[float, ...] = (0.5, 0.75, 1.25, 1.5)
"""The paper's body mass scales."""
ACTION_NOISE_SIGMAS: tuple[float, ...] = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3)
"""The paper's action-noise sigmas, relative to half the action range."""
OBSERVATION_NOISE_SIGMAS: tuple[float, ...] = (0.02, 0.04, 0.06, 0.08, 0.1)
"""The paper's observation-noise sigmas, absolute (in the observation's units)."""
PAPER_GRIDS: dict[str, tuple[float, ...]] = {
    "mass": MASS_SCALES,
    "action_noise": ACTION_NOISE_SIGMAS,
    "obs_noise": OBSERVATION_NOISE_SIGMAS,
}
"""Perturbation name (``mass``, ``action_noise``, ``obs_noise``) -> the paper's levels."""

STRESS_LEVELS: dict[str, tuple[float, float, float]] = {
    # From the search of the confirmatory walker study on three SAC walker policies
    # (docs/results/study_walker_confirm.md); mass: the heavier side (lighter never loses 30%).
    "mass": (1.3, 1.5, 1.8),
    "action_noise": (0.52, 0.72, 0.96),
    "obs_noise": (0.27, 0.37, 0.49),
    # Measured on one SAC walker policy, 2026-12-18 (docs/perturbations/index.md).
    "friction": (0.17, 0.13, 0.1),
    "actuator_strength": (0.81, 0.74, 0.62),
    "gravity_scale": (1.24, 1.34, 1.65),
    "push": (0.67, 0.98, 1.46),
    "delay": (1.0, 2.0, 3.0),  # whole control steps
    "dropped_actions": (0.19, 0.29, 0.38),
    "stuck_actions": (0.24, 0.33, 0.4),
    "dropped_obs": (0.06, 0.13, 0.19),
}
"""Perturbation name -> its easy, medium and hard level (the ``stress`` grid)."""
# In the registry's order, as tables and figures show them.
STRESS_GRIDS: dict[str, tuple[float, ...]] = {name: STRESS_LEVELS[name] for name in PERTURBATIONS}
"""Perturbation name -> the stress grid's levels (easy, medium, hard)."""
GRIDS: dict[str, dict[str, tuple[float, ...]]] = {"paper": PAPER_GRIDS, "stress": STRESS_GRIDS}
"""Grid name -> perturbation name -> levels: what ``terl evaluate --grid`` chooses."""


def perturbation(name: str) -> Perturbation:
    """The registry's entry of ``name``.

    Raises:
        ValueError: If no perturbation has that name (the message lists the known ones).
    """
    if name not in PERTURBATIONS:
        raise ValueError(f"unknown perturbation {name!r}; known: {', '.join(PERTURBATIONS)}")
    return PERTURBATIONS[name]


def grid_levels(grid: str) -> dict[str, tuple[float, ...]]:
    """A copy of the named grid's levels.

    Raises:
        ValueError: If there is no such grid.
    """
    if grid not in GRIDS:
        raise ValueError(f"unknown grid {grid!r}; known: {', '.join(GRIDS)}")
    return dict(GRIDS[grid])


def ordered(names: Iterable[str]) -> list[str]:
    """Perturbation names in the registry's order, unknown ones after them, sorted.

    Example:
        >>> ordered(["obs_noise", "wind", "mass", "obs_noise"])
        ['mass', 'obs_noise', 'wind']
    """
    names = set(names)
    return [n for n in PERTURBATIONS if n in names] + sorted(names - set(PERTURBATIONS))


def definitions(names: Iterable[str]) -> dict[str, str]:
    """Name -> :attr:`Perturbation.definition` of each (known) name."""
    return {n: PERTURBATIONS[n].definition for n in names if n in PERTURBATIONS}


def identity_level(name: str, default: float | None = None) -> float | None:
    """The identity level of a perturbation; ``default`` for a name not in the registry."""
    entry = PERTURBATIONS.get(name)
    return default if entry is None else entry.identity


def check_grid(grid: Mapping[str, Iterable[float]]) -> dict[str, tuple[float, ...]]:
    """Checked levels of each perturbation, in order and without repeats.

    Raises:
        ValueError: For an unknown name, no levels, or a level out of the perturbation's range.
    """
    checked: dict[str, tuple[float, ...]] = {}
    for name, levels in grid.items():
        entry = perturbation(name)
        values = tuple(dict.fromkeys(entry.check(v) for v in levels))
        if not values:
            raise ValueError(f"perturbation {name!r} has no levels")
        checked[name] = values
    return checked


def resolve_perturbations(
    perturbations: Mapping[str, Sequence[float]] | Sequence[str] | None,
    grid: str = "paper",
) -> dict[str, tuple[float, ...]]:
    """Perturbation name -> levels: ``None`` for the grid, names for their levels in the grid.

    Args:
        perturbations: ``None``: every perturbation of ``grid``; names (``["mass", "push"]``):
            those, at their levels in ``grid``; ``{name: levels}``: those levels (``grid`` is
            not used).
        grid: ``"paper"`` (the paper's three perturbations and levels) or ``"stress"`` (easy,
            medium and hard levels of every perturbation), see :data:`GRIDS`.

    Example:
        >>> resolve_perturbations(["delay"], grid="stress")
        {'delay': (1.0, 2.0, 3.0)}

    Raises:
        ValueError: For an unknown name or grid, a name the grid has no levels for, an empty
            grid, or a level out of the perturbation's range (mass scale finite and > 0, sigma
            finite and >= 0, probability in [0, 1], delay a whole number >= 0, ...).
    """
    levels = grid_levels(grid)
    if perturbations is None:
        return levels
    if isinstance(perturbations, str):
        perturbations = [perturbations]
    if not isinstance(perturbations, Mapping):
        for name in perturbations:
            perturbation(name)  # unknown names first: their message lists the known ones
            if name not in levels:
                raise ValueError(
                    f"perturbation {name!r} has no levels in the {grid} grid: give its levels "
                    f"({{{name!r}: [...]}}, terl evaluate --levels {name}=...), or choose "
                    f"another grid ({', '.join(g for g in GRIDS if name in GRIDS[g])})"
                )
        perturbations = {name: levels[name] for name in perturbations}
    return check_grid(perturbations)
