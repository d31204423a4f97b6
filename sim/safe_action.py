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

Both read the true state (as the brake always did), not the rig's sensors; the law is
designed for the drive without its lag and delay (``sim.actuator``), through which its
force passes like any command.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

import model
from model import POS, SWAY, VEL, PlantParams
from sim.settings import HoldSettings, SimSettings


def hold_gain(truth: PlantParams, hold: HoldSettings, dt: float) -> np.ndarray:
    """The LQR gain K (3, 10) of u = u_eq − K (x − x_hold) on the plant linearised about
    its upright rest and discretised at ``dt`` s (zero-order hold), Bryson-weighted by
    ``hold``."""
    plant = model.Plant(truth)
    A, B = plant.linearize()
    Ad, Bd = model.zoh(A, B, dt)
    q = np.zeros(model.N_STATES)
    q[POS] = 1.0 / hold.position**2
    q[VEL] = 1.0 / hold.velocity**2
    q[SWAY] = 1.0 / (truth.l * np.sin(np.radians(hold.sway_deg))) ** 2
    Q = np.diag(q)
    R = np.eye(model.N_INPUTS) / hold.force**2
    P = solve_discrete_are(Ad, Bd, Q, R)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


class SafeAction:
    """The safe action of one rig (see the module docstring).

    Args:
        truth: the simulated plant's parameters.
        settings: the sim's settings (``hold``, ``brake_gain``, ``actuator``'s limits).
        dt: the sim's step, s.
    """

    def __init__(self, truth: PlantParams, settings: SimSettings, dt: float):
        self._gravity = np.array([0.0, 0.0, truth.total_mass * truth.g])
        self._brake_gain = settings.brake_gain
        self._force_min = np.array(settings.actuator.force_min, dtype=float)
        self._force_max = np.array(settings.actuator.force_max, dtype=float)
        self._gain = hold_gain(truth, settings.hold, dt) if truth.sign > 0 else None

    def force(self, x: np.ndarray, hold: np.ndarray) -> np.ndarray:
        """The safe force (3,), N, in the true state ``x`` (10,) with the hold point
        ``hold`` (3,), m (unused by the brake)."""
        if self._gain is None:
            return self._gravity - self._brake_gain * x[VEL]
        deviation = x.copy()
        deviation[POS] -= hold
        return (self._gravity - self._gain @ deviation).clip(self._force_min, self._force_max)
