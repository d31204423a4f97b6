"""The anti-sway controller: Ruckig reference, OSQP MPC, fallbacks."""

from controller.mpc import AntiSwayController, StepStats, Tuning
from controller.reference import Reference, ReferenceSamples, TargetError
from controller.settings import (
    ControllerSettings,
    Limits,
    ReferenceLimits,
    SolverSettings,
    TelemetrySettings,
    Weights,
)

__all__ = [
    "AntiSwayController",
    "ControllerSettings",
    "Limits",
    "Reference",
    "ReferenceLimits",
    "ReferenceSamples",
    "SolverSettings",
    "StepStats",
    "TargetError",
    "TelemetrySettings",
    "Tuning",
    "Weights",
]
