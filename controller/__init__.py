"""The anti-sway controller: Ruckig reference, OSQP MPC, fallbacks.

The controller itself (:mod:`controller.mpc` and its parts, with SciPy and OSQP) is
imported on first use of its names: the settings types and laws are what the config,
the messages and the sim need, and importing SciPy costs every such process about 0.15 s.
"""

import importlib
from typing import TYPE_CHECKING

from controller.laws import ControlLaw
from controller.reference import Reference, ReferenceSamples, TargetError, horizontal_accel_cap
from controller.settings import (
    ControllerSettings,
    DelaySettings,
    EstimatorSettings,
    Limits,
    PlanSettings,
    ReferenceLimits,
    SolverSettings,
    TelemetrySettings,
    Weights,
)

if TYPE_CHECKING:
    from controller.mpc import AntiSwayController, StepStats, Tuning
    from controller.planning import build_reference, plan_start

#: The names imported when first asked for, and the modules that provide them.
_LAZY = {
    "AntiSwayController": "controller.mpc",
    "StepStats": "controller.mpc",
    "Tuning": "controller.mpc",
    "build_reference": "controller.planning",
    "plan_start": "controller.planning",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'controller' has no attribute {name!r}")


__all__ = [
    "AntiSwayController",
    "ControlLaw",
    "ControllerSettings",
    "DelaySettings",
    "EstimatorSettings",
    "Limits",
    "PlanSettings",
    "Reference",
    "ReferenceLimits",
    "ReferenceSamples",
    "SolverSettings",
    "StepStats",
    "TargetError",
    "TelemetrySettings",
    "Tuning",
    "Weights",
    "build_reference",
    "horizontal_accel_cap",
    "plan_start",
]
