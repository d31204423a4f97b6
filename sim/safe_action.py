"""What the rig's drive does on its own when commands stop (``Simulator.safe_force``).

- **Inverted pole**: braking cannot hold it (cut mid-move, it falls within 0.4 s), so
  the drive runs a local stabilising law, as balancing rigs do: an LQR about the upright
  rest at a *hold point*, the end-effector's position when the safe action began. The
  gain is computed once, from the plant linearised about that rest (``model.Plant``;
  the dynamics do not depend on the position, so one gain holds anywhere), discretised
  at the sim's step with the force held over it (``model.zoh``), by the discrete
  algebraic Riccati equation (scipy), with Bryson's weights (``sim.hold``). Its force
  is saturated at the actuator's limits.
- **Hanging load**: gravity compensation and braking of the end-effector
  (``sim.brake_gain``): a crane's drives stop the trolley when their commands stop, and
  the load hangs stable on its own. A position-holding LQR would damp the swing faster
  but move the trolley back on its own, uncommanded, during a cut; a stopped trolley is
  what people near a crane expect.
- **Hoisting crane**: the same brake on the trolley, and the winch held: its force that
  holds the load at rest (F_w = −m_s g, pulling in) minus ``brake_gain`` · L̇, so the rope
  stops paying out or in and the load hangs on it.

Both brakes are saturated at the actuator's limits, like the LQR.

With drives in speed mode (``sim.actuator.mode``) the safe command is a speed setpoint:
zero for the brakes (each drive's speed loop stops its axis, the winch's included, at its
acceleration and force limits), and for the inverted pole the same LQR designed on the
plant driven in speed mode (sim/speed_drive.py, linearised about the upright rest), its
setpoint's unit cost ``hold.velocity``.

All read the true state (as the brake always did), not the rig's sensors; the law is
designed for the drive without its lag and delay (``sim.actuator``), through which its
command passes like any other.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

import model
from model import POS, SWAY, VEL, PlantParams
from sim.plants import SimPlant
from sim.settings import HoldSettings, SimSettings
from sim.speed_drive import drive_vector, speed_jacobians


def _weights(length: float, hold: HoldSettings) -> np.ndarray:
    """The hold's state weights Q (10, 10): Bryson's rule on position, velocity and sway."""
    q = np.zeros(model.N_STATES)
    q[POS] = 1.0 / hold.position**2
    q[VEL] = 1.0 / hold.velocity**2
    q[SWAY] = 1.0 / (length * np.sin(np.radians(hold.sway_deg))) ** 2
    return np.diag(q)


def _lqr(A: np.ndarray, B: np.ndarray, dt: float, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The discrete LQR gain K (3, 10) of (A, B) held over ``dt`` s (zero-order hold)."""
    Ad, Bd = model.zoh(A, B, dt)
    P = solve_discrete_are(Ad, Bd, Q, R)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


def hold_gain(truth: PlantParams, hold: HoldSettings, dt: float) -> np.ndarray:
    """The LQR gain K (3, 10) of u = u_eq − K (x − x_hold) on the plant linearised about
    its upright rest and discretised at ``dt`` s (zero-order hold), Bryson-weighted by
    ``hold``."""
    A, B = model.Plant(truth).linearize()
    R = np.eye(model.N_INPUTS) / hold.force**2
    return _lqr(A, B, dt, _weights(truth.l, hold), R)


def speed_hold_gain(plant: SimPlant, settings: SimSettings, dt: float) -> np.ndarray:
    """The LQR gain K (3, 10) of v_sp = −K (x − x_hold) on the plant driven in speed mode
    (``settings.actuator``), linearised about its upright rest; weighted as
    :func:`hold_gain`, the setpoint's unit cost ``hold.velocity`` m/s."""
    x, v, f_s = np.zeros(model.N_STATES), np.zeros(model.N_INPUTS), np.zeros(3)
    rest = speed_jacobians(plant.kind)(x, v, f_s, plant.p, drive_vector(settings.actuator))
    A, B = (np.array(m) for m in rest)
    hold = settings.hold
    R = np.eye(model.N_INPUTS) / hold.velocity**2
    return _lqr(A, B, dt, _weights(plant.params.l, hold), R)


class SafeAction:
    """The safe action of one rig (see the module docstring).

    Args:
        plant: the simulated plant.
        settings: the sim's settings (``hold``, ``brake_gain``, ``actuator``'s mode and limits).
        dt: the sim's step, s.
    """

    def __init__(self, plant: SimPlant, settings: SimSettings, dt: float):
        act = settings.actuator
        if act.mode == "force":
            self._rest = plant.hold_force
            self._brake_gain = settings.brake_gain
            self._low = np.array(act.force_min, dtype=float)
            self._high = np.array(act.force_max, dtype=float)
            gain = hold_gain(plant.params, settings.hold, dt) if plant.upright else None
        else:  # setpoints: zero holds, the drives brake by themselves, no limits of their own
            self._rest = np.zeros(model.N_INPUTS)
            self._brake_gain = 0.0
            self._low, self._high = np.full(3, -np.inf), np.full(3, np.inf)
            gain = speed_hold_gain(plant, settings, dt) if plant.upright else None
        self._gain = gain

    def command(self, x: np.ndarray, hold: np.ndarray) -> np.ndarray:
        """The safe command (3,) (force N, or speed setpoints m/s) in the true state ``x``
        (10,) with the hold point ``hold`` (3,), m (unused by the brakes)."""
        if self._gain is None:
            brake = self._rest - self._brake_gain * x[VEL]
            return brake.clip(self._low, self._high)
        deviation = x.copy()
        deviation[POS] -= hold
        return (self._rest - self._gain @ deviation).clip(self._low, self._high)
