"""The simulated UR5e fruit world: model, task, perturbations, expert, renderer.

Public API (see docs/CONTRACTS.md)::

    from leapbot_lite.sim import WorldConfig, make_env, Expert, rollout, PERTURBATION_AXES

Imports are lazy so ``import leapbot_lite.sim`` stays cheap (MuJoCo loads on first use).
"""

from __future__ import annotations

import importlib

from leapbot_lite.sim.perturbations import PERTURBATION_AXES  # noqa: F401 (no MuJoCo at import)

# The simulator's behaviour version, part of every cache key (via the ``demos`` config): bump it
# whenever a change under sim/ changes what an episode contains.
SIM_VERSION = 1

_LAZY = {
    "WorldConfig": "leapbot_lite.sim.task",
    "make_env": "leapbot_lite.sim.task",
    "UR5FruitEnv": "leapbot_lite.sim.task",
    "Expert": "leapbot_lite.sim.expert",
    "rollout": "leapbot_lite.sim.expert",
    "dh_fk": "leapbot_lite.sim.ur5",
}

__all__ = ["PERTURBATION_AXES", "SIM_VERSION", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'leapbot_lite.sim' has no attribute {name!r}")
