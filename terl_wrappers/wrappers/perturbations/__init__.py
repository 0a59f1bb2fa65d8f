"""Zero-shot perturbations: physics changes, pushes, action faults and observation faults.

Each wrapper changes one thing and leaves everything else as it was, so that a trained policy can
be evaluated under a perturbation it never saw in training.

Physics (:mod:`~terl_wrappers.wrappers.perturbations.physics`), relative to the model's nominal
values, applied once however often the env is reset and restored on ``close``:

* :class:`MassScale` multiplies the masses (and inertias) of the robot's bodies by a factor;
* :class:`FrictionScale` multiplies the contact friction of the geoms;
* :class:`ActuatorStrength` multiplies the actuators' force (gain, bias and force range);
* :class:`GravityScale` multiplies the gravity.

Pushes (:mod:`~terl_wrappers.wrappers.perturbations.pushes`):

* :class:`RandomPush` pushes the robot's root body with random force impulses.

Action faults (:mod:`~terl_wrappers.wrappers.perturbations.actions`):

* :class:`ActionNoise` adds Gaussian noise to every action, relative to the action range;
* :class:`ActionDelay` performs every action a number of steps late;
* :class:`DroppedActions` replaces actions by zeros with a probability;
* :class:`StuckActions` repeats the previous action with a probability.

Observation faults (:mod:`~terl_wrappers.wrappers.perturbations.observations`):

* :class:`ObservationNoise` adds Gaussian noise to every observation;
* :class:`DroppedObservations` zeroes observation entries, or holds them, with a probability.

The random wrappers draw from their own generator, seeded by ``seed`` at construction and reseeded
by ``reset(seed=...)``, so that an evaluation is reproducible and two wrappers of one stack never
draw the same numbers. Every wrapper survives ``copy.deepcopy`` and pickling (so it can be built
in an ``AsyncVectorEnv``'s sub-processes): a copy behaves like the original and never touches it.

What the families share: the noises are Gymnasium's own kinds, :class:`ActionNoise` an
``ActionWrapper`` (:meth:`ActionNoise.action` is the noisy action the inner env performs) and
:class:`ObservationNoise` an ``ObservationWrapper`` (:meth:`ObservationNoise.observation`); the
physics wrappers have one ``scale``, ``applied``, ``restore`` and ``reapply``; the faults that
come and go (:class:`DroppedActions`, :class:`StuckActions`, :class:`DroppedObservations`) follow
one schedule, with one ``probability``, ``steps`` and ``per_entry``.
"""

from __future__ import annotations

from terl_wrappers.wrappers.perturbations.actions import (
    ActionDelay,
    ActionNoise,
    DroppedActions,
    StuckActions,
)
from terl_wrappers.wrappers.perturbations.observations import (
    DroppedObservations,
    ObservationNoise,
)
from terl_wrappers.wrappers.perturbations.physics import (
    ActuatorStrength,
    FrictionScale,
    GravityScale,
    MassScale,
)
from terl_wrappers.wrappers.perturbations.pushes import RandomPush

__all__ = [
    "ActionDelay",
    "ActionNoise",
    "ActuatorStrength",
    "DroppedActions",
    "DroppedObservations",
    "FrictionScale",
    "GravityScale",
    "MassScale",
    "ObservationNoise",
    "RandomPush",
    "StuckActions",
]
