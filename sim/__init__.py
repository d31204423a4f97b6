"""The simulator: the full nonlinear plant with actuator, noise, disturbances and faults."""

from sim.settings import (
    ActuatorSettings,
    Impulse,
    NoiseSettings,
    PlantOverrides,
    SimSettings,
    WindSettings,
)

__all__ = [
    "ActuatorSettings",
    "Impulse",
    "NoiseSettings",
    "PlantOverrides",
    "SimSettings",
    "WindSettings",
]
