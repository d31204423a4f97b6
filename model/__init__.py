"""The plant: parameters, Lagrangian derivation, linearisation, discretisation."""

from model.geometry import (
    NU,
    NX,
    POS,
    SWAY,
    SWAY_RATE,
    VEL,
    sphere_position,
    sway_angle,
    sway_deg,
)
from model.linear import expm, zoh
from model.params import Configuration, PlantParams, SettingsError
from model.plant import (
    N_INPUTS,
    N_STATES,
    CasadiFunctions,
    DomainError,
    Plant,
    casadi_functions,
    q_qdot,
    state_of,
)

__all__ = [
    "NU",
    "NX",
    "N_INPUTS",
    "N_STATES",
    "POS",
    "SWAY",
    "SWAY_RATE",
    "VEL",
    "CasadiFunctions",
    "Configuration",
    "DomainError",
    "Plant",
    "PlantParams",
    "SettingsError",
    "casadi_functions",
    "expm",
    "q_qdot",
    "sphere_position",
    "state_of",
    "sway_angle",
    "sway_deg",
    "zoh",
]
