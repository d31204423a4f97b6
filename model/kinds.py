"""The kinds of plant and their derived equations, by one name each.

``"inverted"`` and ``"hanging"`` are model/plant.py's pole on a cartesian end-effector
(``PlantParams.configuration``); ``"hoist"`` is model/hoist.py's hoisting crane
(``HoistParams``). All share the state layout (10,), the input size (3,), the load force
``f_s`` (3,) N and a parameter vector ``p`` (4,) (each params type's ``as_vector``), so a
tool built on these Functions (the sim's step, the acceleration-input form) serves every kind.
"""

from __future__ import annotations

from functools import cache
from typing import Literal

import casadi as ca

from model.hoist import HoistFunctions, HoistParams, hoist_functions
from model.params import PlantParams
from model.plant import CasadiFunctions, casadi_functions

PlantKind = Literal["inverted", "hanging", "hoist"]
KINDS: tuple[PlantKind, ...] = ("inverted", "hanging", "hoist")


def kind_of(params: PlantParams | HoistParams) -> PlantKind:
    """The kind of plant ``params`` describe; TypeError for anything else."""
    if isinstance(params, HoistParams):
        return "hoist"
    if isinstance(params, PlantParams):
        return params.configuration
    raise TypeError(
        f"a plant's parameters must be a PlantParams or a HoistParams (got {type(params).__name__})"
    )


def derived(kind: PlantKind) -> CasadiFunctions | HoistFunctions:
    """The derived CasADi Functions of ``kind`` (built once per kind)."""
    if kind == "hoist":
        return hoist_functions()
    if kind in ("inverted", "hanging"):
        return casadi_functions(kind)
    raise ValueError(f"plant kind must be one of {KINDS} (got {kind!r})")


@cache
def load_jacobian(kind: PlantKind) -> ca.Function:
    """(q (5,), p (4,)) -> J_B = ∂r_B/∂q (3, 5): the load's (sphere's) Jacobian, through which
    a force or an impulse on it enters (the hoist's does not depend on p)."""
    functions = derived(kind)
    if isinstance(functions, HoistFunctions):
        q, p = ca.SX.sym("q", 5), ca.SX.sym("p", 4)
        j_b = functions.load_jacobian(q)
        return ca.Function("load_jacobian", [q, p], [j_b], ["q", "p"], ["J_B"])
    return functions.sphere_jacobian
