"""The plant: parameters, Lagrangian derivation, linearisation, discretisation."""

from model.linear import expm, zoh
from model.params import Configuration, PlantParams
from model.plant import (
    N_INPUTS,
    N_STATES,
    POS,
    SWAY,
    SWAY_RATE,
    VEL,
    CasadiFunctions,
    DomainError,
    Plant,
    casadi_functions,
)

__all__ = [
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
    "casadi_functions",
    "expm",
    "zoh",
]
