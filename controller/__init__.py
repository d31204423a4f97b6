"""The anti-sway controller: Ruckig reference, OSQP MPC, fallbacks."""

from controller.settings import (
    ControllerSettings,
    Limits,
    ReferenceLimits,
    SolverSettings,
    TelemetrySettings,
    Weights,
)

__all__ = [
    "ControllerSettings",
    "Limits",
    "ReferenceLimits",
    "SolverSettings",
    "TelemetrySettings",
    "Weights",
]
