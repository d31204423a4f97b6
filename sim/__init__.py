"""The simulator: the full nonlinear plant with actuator, noise, disturbances and faults."""

from sim.faults import Fault, FaultKind, fault_of
from sim.settings import (
    ActuatorSettings,
    HoldSettings,
    Impulse,
    NoiseSettings,
    PlantOverrides,
    SimSettings,
    WindSettings,
)
from sim.simulator import Simulator

__all__ = [
    "ActuatorSettings",
    "Fault",
    "FaultKind",
    "HoldSettings",
    "Impulse",
    "NoiseSettings",
    "PlantOverrides",
    "SimSettings",
    "Simulator",
    "WindSettings",
    "fault_of",
]
