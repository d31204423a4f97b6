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

    @property
    def disturbance(self) -> np.ndarray:
        """[d_u (3) N, d_s (2) N], the current estimate (zeros before the first update)."""
        return np.zeros(ND) if self.z is None else self.z[NX:].copy()

    def reset(self, x: np.ndarray) -> None:
        """Start from a measured state with no disturbance."""
        self.z = np.r_[x, np.zeros(ND)]

    def update(
        self, y: np.ndarray, u_applied: np.ndarray, drift: np.ndarray | None = None
    ) -> np.ndarray:
        """One predict-correct step: measurement y (10,) taken after u_applied (3,) N
        was held for one period. Returns the filtered state (10,).

        ``drift`` (10,) is what the nonlinear plant does beyond the linear model over
        the period along a planned trajectory, ``x*ₖ₊₁ − A x*ₖ − B (u*ₖ − u_op)``: with
        it the prediction is linear about the plan, not about the equilibrium, so a
        large planned lean is not booked as a disturbance.
        """
        if self.z is None:
            self.reset(y)
            return self.z[:NX]
        z_pred = self.A @ self.z
        z_pred += self.B @ u_applied
        z_pred -= self._B_u_op
        if drift is not None:
            z_pred[:NX] += drift
        innovation = y - z_pred[:NX]
        if (np.abs(innovation) > self.gate).any():  # a push: jump, keep d
            z_pred[:NX] = y
            self.jumps += 1
        else:
            z_pred += self.L @ innovation
        self.z = z_pred
        return self.z[:NX]
