"""A drive in speed mode (``ActuatorSettings.mode = "speed"``): its own first-order speed loop
with an acceleration limit, applying the force the plant's acceleration-input form
(model/acceleration_input.py) says that takes, within the force limits.

With the drive vector ``d = [τ, a_max (3), f_min (3), f_max (3)]`` (10,)
(:func:`drive_vector`), the speed setpoints ``v_sp`` (3,) m/s, the drive's force noise
``w`` (3,) N and ``v = x[VEL]`` (the actuated coordinates' rates):

    a = clip((v_sp − v)/τ, −a_max, a_max)          the speed loop's acceleration
    u = clip(u_a(x, a, f_s), f_min, f_max) + w      u_a: the force that achieves a
    ẋ = f(x, u, f_s)                                the plant's force dynamics

Within the force limits the axes accelerate at ``a`` exactly (the acceleration-input form's
force fed to the force dynamics gives ``a`` back), whatever the load does: the loop is the
first-order lag of the ACADO/acados crane examples. At a limit the force saturates and the
axis accelerates as much as the saturated force lets it, like a drive at its current
limit: the force limits stay the drive's physical bound in both modes (prescribing ``a``
regardless would let a setpoint pull any force, e.g. a winch through a slack rope).
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from model.acceleration_input import acceleration_input
from model.geometry import NU, NX, VEL
from model.kinds import PlantKind, derived
from sim.settings import ActuatorSettings

#: Size of the drive vector d.
N_DRIVE = 10


def drive_vector(actuator: ActuatorSettings) -> np.ndarray:
    """d (10,) = [τ s, a_max (3,) m/s², f_min (3,) N, f_max (3,) N] of ``actuator``."""
    return np.array(
        [
            actuator.speed_time_constant_s,
            *actuator.max_accel,
            *actuator.force_min,
            *actuator.force_max,
        ],
        dtype=float,
    )


def _symbols():
    return (
        ca.SX.sym("x", NX),
        ca.SX.sym("v_sp", NU),
        ca.SX.sym("w", NU),
        ca.SX.sym("f_s", 3),
        ca.SX.sym("p", 4),
        ca.SX.sym("d", N_DRIVE),
    )


def _force(kind: PlantKind, x, v_sp, w, f_s, p, d):
    """The drive's force u (3,) N, as an expression (see the module docstring)."""
    tau, a_max, f_min, f_max = d[0], d[1:4], d[4:7], d[7:10]
    a = ca.fmin(ca.fmax((v_sp - x[VEL]) / tau, -a_max), a_max)
    _, u = acceleration_input(kind)(x, a, f_s, p)
    return ca.fmin(ca.fmax(u, f_min), f_max) + w


@cache
def drive_force(kind: PlantKind) -> ca.Function:
    """(x (10,), v_sp (3,), w (3,), f_s (3,), p (4,), d (10,)) -> u (3,) N: the force the
    drive applies in state x."""
    x, v_sp, w, f_s, p, d = _symbols()
    return ca.Function(
        f"drive_force_{kind}",
        [x, v_sp, w, f_s, p, d],
        [_force(kind, x, v_sp, w, f_s, p, d)],
        ["x", "v_sp", "w", "f_s", "p", "d"],
        ["u"],
    )


@cache
def speed_rhs(kind: PlantKind) -> ca.Function:
    """(z (13,), v_sp, w, f_s, p, d) -> ż (13,): the state's rate and the drive's force, with
    ``z = [x (10,), ∫u dt (3,)]``, so integrating z gives the force's integral too."""
    _, v_sp, w, f_s, p, d = _symbols()
    z = ca.SX.sym("z", NX + NU)
    u = drive_force(kind)(z[:NX], v_sp, w, f_s, p, d)
    zdot = ca.vertcat(derived(kind).dynamics(z[:NX], u, f_s, p), u)
    names = ["z", "v_sp", "w", "f_s", "p", "d"], ["zdot"]
    return ca.Function(f"speed_rhs_{kind}", [z, v_sp, w, f_s, p, d], [zdot], *names)


@cache
def speed_jacobians(kind: PlantKind) -> ca.Function:
    """(x (10,), v_sp (3,), f_s (3,), p (4,), d (10,)) -> (∂ẋ/∂x (10,10), ∂ẋ/∂v_sp (10,3)) of
    the plant driven in speed mode, without noise (where a limit is active, its side's)."""
    x, v_sp, _, f_s, p, d = _symbols()
    u = _force(kind, x, v_sp, ca.DM.zeros(NU), f_s, p, d)
    xdot = derived(kind).dynamics(x, u, f_s, p)
    return ca.Function(
        f"speed_jacobians_{kind}",
        [x, v_sp, f_s, p, d],
        [ca.jacobian(xdot, x), ca.jacobian(xdot, v_sp)],
        ["x", "v_sp", "f_s", "p", "d"],
        ["A", "B"],
    )
