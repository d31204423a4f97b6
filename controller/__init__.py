"""The anti-sway controller: Ruckig reference, OSQP MPC, fallbacks."""

from controller.laws import ControlLaw
from controller.mpc import AntiSwayController, StepStats, Tuning, build_reference, plan_start
from controller.reference import Reference, ReferenceSamples, TargetError, horizontal_accel_cap
from controller.settings import (
    ControllerSettings,
    EstimatorSettings,
    Limits,
    PlanSettings,
    ReferenceLimits,
    SolverSettings,
    TelemetrySettings,
    Weights,
)

__all__ = [
    "AntiSwayController",
    "ControlLaw",
    "ControllerSettings",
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
