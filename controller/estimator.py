"""Offset-free estimation: what the model gets wrong, as constant disturbances.

The linear model is augmented with five constant disturbances (Pannocchia &
Rawlings' offset-free MPC): force offsets ``d_u`` (3, N) on the end-effector's
axes, entering like the input, and a horizontal force ``d_s`` (2, N) on the
sphere. At the equilibrium the two act on different states (``d_u`` on the
end-effector's acceleration, ``d_s`` only on the sphere's relative one), so with
the full state measured both are observable. A steady-state Kalman filter
estimates state and disturbances; ``DisturbanceEstimator.steady`` maps them to the
steady state ``(Δx, Δu)`` they imply at the same end-effector position — the
lean a steady push calls for and the force that cancels it — so the MPC works in
deviation coordinates about it and has no steady-state error.

A push on the sphere changes its velocity at once, which in one step looks just
like a large sphere force; booked as a disturbance it would shift the lean the MPC
aims for (measured: the push scenario's peak sway doubled, 4.2° → 8.9°). An
innovation beyond ``jump_gate`` standard deviations is therefore taken as a jump:
the state estimate takes the measurement and the disturbance estimate stays.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from controller.settings import ControllerSettings
from model import NU, NX, Plant, PlantParams, zoh

ND = 5  # disturbances: d_u (3), d_s (2)
#: The update's input s = [z (15); u_applied (3); y (10); drift (10); 1]: its slices.
S_Z, S_U, S_Y, S_DRIFT, S_ONE = slice(0, 15), slice(15, 18), slice(18, 28), slice(28, 38), 38
S_SIZE = 39


class DisturbanceEstimator:
    """Kalman filter on ``[x (10); d_u (3); d_s (2)]`` for one plant and settings.

    Args:
        plant: the model's parameters.
        settings: the controller's settings (dt, estimator).
    """

    def __init__(self, plant: PlantParams, settings: ControllerSettings):
        est = settings.estimator
        dt = settings.dt
        model = Plant(plant)
        A, B = model.linearize()
        B_s = model.sphere_force_matrix()[:, :2]
        Ad, Bd_all = zoh(A, np.hstack([B, B_s]), dt)
        self.A = np.block([[Ad, Bd_all], [np.zeros((ND, NX)), np.eye(ND)]])  # (15, 15)
        self.B = np.vstack([Bd_all[:, :NU], np.zeros((ND, NU))])  # (15, 3)
        C = np.hstack([np.eye(NX), np.zeros((NX, ND))])
        self.u_op = model.equilibrium()[1]
        self._B_u_op = self.B @ self.u_op

        vel = est.model_std**2
        q_diag = np.r_[
            np.full(3, 1e-3 * vel),
            np.full(3, vel),
            np.full(2, 1e-3 * vel),
            np.full(2, vel),
            np.full(3, est.force_drift**2 * dt),
            np.full(2, est.sphere_force_drift**2 * dt),
        ]
        r_diag = np.r_[
            np.full(3, est.position_std**2),
            np.full(3, est.velocity_std**2),
            np.full(2, est.sway_std**2),
            np.full(2, est.sway_rate_std**2),
        ]
        P = scipy.linalg.solve_discrete_are(self.A.T, C.T, np.diag(q_diag), np.diag(r_diag))
        S = C @ P @ C.T + np.diag(r_diag)
        self.L = P @ C.T @ np.linalg.inv(S)  # (15, 10) measurement-update gain
        self.gate = est.jump_gate * np.sqrt(np.diag(S))  # (10,) innovation bounds

        # Steady state at the origin for a disturbance d: (Ad − I) x + Bd u = −B_dist d,
        # position = 0; unknowns [x; u]. Rows: 10 dynamics + 3 position pins.
        lhs = np.zeros((NX + 3, NX + NU))
        lhs[:NX, :NX] = Ad - np.eye(NX)
        lhs[:NX, NX:] = Bd_all[:, :NU]
        lhs[NX:, :3] = np.eye(3)
        rhs = np.vstack([-Bd_all, np.zeros((3, ND))])
        self.steady = np.linalg.lstsq(lhs, rhs, rcond=None)[0]  # (13, 5): [Δx; Δu] per d
        self.z: np.ndarray | None = None
        self.jumps = 0  # measurement updates that were taken as jumps of the state
        self._maps: tuple | None = None

    @property
    def disturbance(self) -> np.ndarray:
        """[d_u (3) N, d_s (2) N], the current estimate (zeros before the first update)."""
        return np.zeros(ND) if self.z is None else self.z[NX:].copy()

    def reset(self, x: np.ndarray) -> None:
        """Start from a measured state with no disturbance."""
        self.z = np.r_[x, np.zeros(ND)]

    def update_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The update as linear maps of ``s = [z (15); u_applied (3); y (10); drift (10); 1]``
        (:data:`S_SIZE`): ``(normal, jump)``, each (25, S_SIZE). Rows 0–9 of both are the
        innovation in gate units; rows 10–24 the new estimate, ``normal``'s, or ``jump``'s
        when an innovation is beyond ±1. The controller stacks its own maps below them,
        so that a step multiplies once (see :meth:`update` for what they compute)."""
        n = NX + ND
        pred = np.zeros((n, S_SIZE))  # z_pred = A z + B u − B u_op + [drift; 0]
        pred[:, S_Z] = self.A
        pred[:, S_U] = self.B
        pred[:NX, S_DRIFT] = np.eye(NX)
        pred[:, S_ONE] = -self._B_u_op
        innovation = -pred[:NX].copy()  # y − z_pred[:NX]
        innovation[:, S_Y] += np.eye(NX)
        gated = innovation / self.gate[:, None]
        normal = pred + self.L @ innovation
        jump = pred.copy()
        jump[:NX] = 0.0
        jump[:NX, S_Y] = np.eye(NX)
        return np.vstack([gated, normal]), np.vstack([gated, jump])

    def update(
        self, y: np.ndarray, u_applied: np.ndarray, drift: np.ndarray | None = None
    ) -> np.ndarray:
        """One predict-correct step: measurement y (10,) taken after u_applied (3,) N
        was held for one period. Returns the filtered state (10,).

        ``drift`` (10,) is what the nonlinear plant does beyond the linear model over
        the period along a planned trajectory, ``x*ₖ₊₁ − A x*ₖ − B (u*ₖ − u_op)``: with
        it the prediction is linear about the plan, not about the equilibrium, so a
        large planned lean is not booked as a disturbance. An innovation beyond the
        gate is a jump: the state takes the measurement, the disturbance its prediction.
        """
        if self.z is None:
            self.reset(y)
            return self.z[:NX]
        if self._maps is None:
            self._maps = self.update_maps()
        s = np.zeros(S_SIZE)
        s[S_Z], s[S_U], s[S_Y], s[S_ONE] = self.z, u_applied, y, 1.0
        if drift is not None:
            s[S_DRIFT] = drift
        self.take(*self._maps, s)
        return self.z[:NX]

    def take(self, normal: np.ndarray, jump: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Apply :meth:`update_maps`' maps, or maps with more rows stacked below them, to
        s; keep the new estimate (rows 10–24) and count a jump; return the product."""
        out = normal @ s
        if np.abs(out[:NX]).max() > 1.0:  # a push: jump, keep d
            out = jump @ s
            self.jumps += 1
        self.z = out[NX : 2 * NX + ND]
        return out
