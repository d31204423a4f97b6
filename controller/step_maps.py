"""The step's affine maps: from what a step knows to its bounds' shift and its force.

A step knows s = [ẑ (15): the state and disturbance estimate; u_prev (3): the last force
sent, N; 1; ξ* (13): the plan's part of the MPC's initial state (zero without a payload
plan)]. With the estimator's steady-state shift Δ = S d̂ (13: [Δx; Δu]), the MPC's
initial state is ξ₀ = [x̂ − Δx; u_prev − u_op − Δu] = T w + c_ξ on w = [x̂; d̂; u_prev];
the QP rows' bounds shift by G_ξ (ξ₀ − ξ*) + C_rows Δ, and the force less the plan's
and the correction's part is u_op + Δu − K (ξ₀ − ξ*). Both are affine in s, so one
product of a precomposed matrix with s gives them (:class:`StepMaps`).
"""

from __future__ import annotations

import numpy as np

from controller.estimator import ND, NZ
from controller.qp import NU, NX, NXI, CondensedQP

#: Where the plan's part ξ* of ξ₀ starts in w = [x̂, d̂, u_prev, ξ*].
W_PLAN = NX + ND + NU
#: The step's input s = [ẑ (15); u_prev (3); 1; ξ* (13)]: its parts.
S_Z, S_U, S_ONE, S_PLAN = slice(0, NZ), slice(NZ, NZ + NU), NZ + NU, NZ + NU + 1
S_SIZE = S_PLAN + NXI


def step_input() -> np.ndarray:
    """A step input s (S_SIZE,): zero, with its constant 1 and no plan."""
    s = np.zeros(S_SIZE)
    s[S_ONE] = 1.0
    return s


class StepMaps:
    """The maps of one QP and one estimator's steady-state shift.

    Args:
        qp: the condensed QP (its gain K, the rows' G_ξ and C_rows, u_op).
        steady: the estimator's steady-state shift S (13, 5): Δ = S d̂.

    Attributes:
        matrix (m + 3, S_SIZE): s ↦ [the rows' bound shift (m); the force less v₀ and u* (3)].
        T_w (13, 18), c_xi (13,): ξ₀ = T_w [x̂; d̂; u_prev] + c_xi.
        deviation (13, S_SIZE): s ↦ ξ₀ − ξ*, the MPC's initial state about the plan.
        steady (13, 5): S.
    """

    def __init__(self, qp: CondensedQP, steady: np.ndarray):
        T = np.zeros((NX + NU, W_PLAN))
        T[:NX, :NX] = np.eye(NX)
        T[:, NX : NX + ND] = -steady
        T[NX:, NX + ND :] = np.eye(NU)
        c_xi = np.r_[np.zeros(NX), -qp.u_op]
        from_d = np.zeros((NX + NU, W_PLAN))
        from_d[:, NX : NX + ND] = steady
        self.steady = steady
        self.T_w, self.c_xi = T, c_xi
        G_w = np.hstack([qp.G_xi @ T + qp.C_rows @ from_d, -qp.G_xi])
        K_w = np.hstack([-qp.K @ T + from_d[NX:], qp.K])
        w = np.zeros((W_PLAN + NXI, S_SIZE))  # w = [ẑ; u_prev; ξ*] as a map of s
        w[:NZ, S_Z] = np.eye(NZ)
        w[NZ:W_PLAN, S_U] = np.eye(NU)
        w[W_PLAN:, S_PLAN:] = np.eye(NXI)
        shift = G_w @ w
        shift[:, S_ONE] += qp.G_xi @ c_xi
        force = K_w @ w
        force[:, S_ONE] += qp.u_op - qp.K @ c_xi
        self.matrix = np.vstack([shift, force])
        self.deviation = np.zeros((NXI, S_SIZE))
        self.deviation[:, :W_PLAN] = T
        self.deviation[:, S_ONE] = c_xi
        self.deviation[:, S_PLAN:] = -np.eye(NXI)
        self._qp = qp
        self._ahead: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def ahead_maps(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """The predicted stage inputs' changes w_i − w_0, i = 1…m (3m,) as maps (from s
        (3m, S_SIZE), from the first m + 1 stages' v (3m, 3(m+1))): the QP's
        (``CondensedQP.change_maps``) with ξ₀ − ξ* composed in, built once per m."""
        maps = self._ahead.get(m)
        if maps is None:
            from_xi, from_v = self._qp.change_maps(m)
            maps = self._ahead[m] = (from_xi @ self.deviation, from_v)
        return maps

    def initial_state(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The MPC's initial state ξ₀ (13,) for the step input s, and the steady-state
        offset Δx (10,) of the states it predicts."""
        w = s[:W_PLAN]  # [x̂; d̂; u_prev]: s's first two parts, in that order
        return self.T_w @ w + self.c_xi, self.steady[:NX] @ w[NX : NX + ND]
