"""Peer MPC implementations on the project's plant, for the benchmarks.

All peers solve one linear MPC, :class:`RateProblem`, the controller's cost written
the way TinyMPC can express it. TinyMPC takes diagonal Q and R and no cross term,
so the force-rate cost goes in by augmenting the state with the last force and
making the force *change* the input:

    ξ_k = [x_k − x_eq; u_{k−1} − u_op] (13),   w_k = u_k − u_{k−1} (3),
    ξ_{k+1} = Ã ξ_k + B̃ w_k,   Ã = [[A_d, B_d], [0, I]],   B̃ = [B_d; I],
    cost  Σ_{k<N} (ξ_k − ξ̄_k)ᵀ diag(Q, R) (ξ_k − ξ̄_k) + w_kᵀ S w_k  + terminal.

That is the controller's cost (controller/qp.py lqr_terms) with R on u_{k−1}
instead of u_k (a constant shift; u_{N−1} is in the terminal cost), so Q, R, S
are the controller's own. The force box is a *state* box on ξ's last three
entries at stages 1..N (TinyMPC supports state boxes). The controller's soft
constraints (sway, workspace, velocity) are not in the peers' problem: none
binds in the benchmark's move, the force box does.

Peers:
    * :class:`TinyMPCPeer` — TinyMPC 0.0.8 (fixed ρ, its own Riccati terminal cost).
    * :class:`SparseOSQPPeer` — OSQP's textbook sparse MPC: states and inputs as
      variables, dynamics equalities, identity rows for the bounded entries.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from controller.qp import NXI, lqr_terms
from controller.reference import ReferenceSamples
from controller.settings import ControllerSettings
from model import NU, NX, Plant, PlantParams


@dataclass(frozen=True)
class RateProblem:
    """The peers' MPC (see the module docstring). Shapes with N = horizon:

    Attributes:
        A (13, 13), B (13, 3): augmented model Ã, B̃.
        Q (13,): diagonal stage weight on ξ (the controller's Q, then R).
        S (3,): diagonal weight on the force change w.
        P (13, 13): terminal weight, the DARE solution of (Ã, B̃, diag Q, diag S).
        xi_min, xi_max (13,): box on ξ_1..ξ_N (±inf except the force entries).
        N: horizon (stages).
        u_op (3,): the equilibrium force, N.
        plant: the model's parameters (for the reference's feed-forward).
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    S: np.ndarray
    P: np.ndarray
    xi_min: np.ndarray
    xi_max: np.ndarray
    N: int
    u_op: np.ndarray
    plant: PlantParams

    @classmethod
    def build(cls, plant: PlantParams, settings: ControllerSettings) -> RateProblem:
        Ad, Bd = Plant(plant).discretize(settings.dt)
        _, _, _, _, _, Q, R, S = lqr_terms(plant, settings)
        A = np.block([[Ad, Bd], [np.zeros((NU, NX)), np.eye(NU)]])
        B = np.vstack([Bd, np.eye(NU)])
        q = np.concatenate([np.diag(Q), np.diag(R)])
        s = np.diag(S).copy()
        P = scipy.linalg.solve_discrete_are(A, B, np.diag(q), np.diag(s))
        u_op = np.array([0.0, 0.0, plant.total_mass * plant.g])
        lim = settings.limits
        xi_min = np.concatenate([np.full(NX, -np.inf), np.asarray(lim.force_min) - u_op])
        xi_max = np.concatenate([np.full(NX, np.inf), np.asarray(lim.force_max) - u_op])
        return cls(A, B, q, s, 0.5 * (P + P.T), xi_min, xi_max, settings.horizon, u_op, plant)

    def xi0(self, x: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """ξ₀ (13,) from the state x (10,) and the last applied force u_prev (3,) N."""
        return np.concatenate([x, u_prev - self.u_op])

    def xi_ref(self, ref: ReferenceSamples) -> np.ndarray:
        """ξ̄ (N+1, 13) from the reference samples, the controller's feed-forward.

        Like controller/mpc.py: sway offset (l/g)·a, its rate (l/g)·jerk, force m·a;
        ξ̄_k's force part is the force of stage k−1.
        """
        gain = self.plant.sign * self.plant.l / self.plant.g
        u_ref = self.plant.total_mass * ref.acceleration
        return np.hstack(
            [
                ref.position,
                ref.velocity,
                gain * ref.acceleration[:, :2],
                gain * ref.jerk[:, :2],
                np.vstack([u_ref[:1], u_ref[:-1]]),
            ]
        )


class SparseOSQPPeer:
    """OSQP's textbook sparse MPC of :class:`RateProblem`.

    Variables z = [ξ_0 … ξ_N, w_0 … w_{N−1}] (13(N+1) + 3N). Rows: ξ_0 = ξ₀ and the
    dynamics as equalities, then one identity row per bounded entry of ξ_1..ξ_N
    (only the force entries: rows on unbounded entries cost iterations for nothing).
    Each step updates q (reference) and l, u (ξ₀) and solves warm-started.

    Args:
        problem: the MPC.
        settings: OSQP settings.
        terminal, terminal_linear: override the terminal weight (13, 13) and the
            matrix T with linear term −T ξ̄_N (default both ``problem.P``); used to
            pose TinyMPC's exact problem in the agreement test.
    """

    def __init__(
        self,
        problem: RateProblem,
        settings: dict,
        terminal: np.ndarray | None = None,
        terminal_linear: np.ndarray | None = None,
    ):
        pr = problem
        N = pr.N
        self.problem = pr
        PT = pr.P if terminal is None else terminal
        self._T = PT if terminal_linear is None else terminal_linear
        n_xi = NXI * (N + 1)
        self._n_xi = n_xi
        H = sp.block_diag(
            [
                sp.kron(sp.eye(N), sp.diags(pr.Q)),
                sp.csc_matrix(PT),
                sp.kron(sp.eye(N), sp.diags(pr.S)),
            ],
            format="csc",
        )
        Ax = sp.kron(sp.eye(N + 1), -sp.eye(NXI)) + sp.kron(sp.eye(N + 1, k=-1), pr.A)
        Bu = sp.kron(sp.vstack([sp.csc_matrix((1, N)), sp.eye(N)]), pr.B)
        bounded = np.flatnonzero(np.isfinite(pr.xi_min) | np.isfinite(pr.xi_max))
        select = sp.eye(NXI, format="csr")[bounded]
        A_ineq = sp.hstack(
            [
                sp.csc_matrix((len(bounded) * N, NXI)),
                sp.kron(sp.eye(N), select),
                sp.csc_matrix((len(bounded) * N, NU * N)),
            ]
        )
        A = sp.vstack([sp.hstack([Ax, Bu]), A_ineq], format="csc")
        self._l = np.concatenate([np.zeros(n_xi), np.tile(pr.xi_min[bounded], N)])
        self._u = np.concatenate([np.zeros(n_xi), np.tile(pr.xi_max[bounded], N)])
        self._q = np.zeros(H.shape[0])
        self._Qd = pr.Q
        self.solver = osqp.OSQP()
        self.solver.setup(H, self._q, A, self._l, self._u, **settings)
        self.result = None

    def step(self, xi0: np.ndarray, xi_ref: np.ndarray) -> np.ndarray:
        """w_0 (3,) for ξ₀ (13,) and ξ̄ (N+1, 13); ``result`` holds OSQP's result."""
        N = self.problem.N
        q = self._q
        q[: NXI * N] = -(xi_ref[:N] * self._Qd).ravel()
        q[NXI * N : self._n_xi] = -self._T @ xi_ref[N]
        self._l[:NXI] = -xi0
        self._u[:NXI] = -xi0
        self.solver.update(q=q, l=self._l, u=self._u)
        self.result = self.solver.solve()
        return self.result.x[self._n_xi : self._n_xi + NU]

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """The last solution: ξ (N+1, 13) and w (N, 3)."""
        z = self.result.x
        return z[: self._n_xi].reshape(-1, NXI), z[self._n_xi :].reshape(-1, NU)


class TinyMPCPeer:
    """TinyMPC 0.0.8 on :class:`RateProblem`.

    TinyMPC solves Q + ρI and R + ρI where it is given Q and R (its Python setup adds
    ρ and its C++ cache adds it again; the ADMM's own ρ cancels one), so it is given
    Q − ρI and S − ρI. Its terminal cost is its own: the Riccati matrix P∞ of
    (Q + ρI, S + ρI), iterated to ‖ΔK‖ < 1e-5, entering as ½ξᵀ(P∞ − ρI)ξ − ξ̄ᵀP∞ξ
    (:meth:`terminal`); it accepts no DARE matrix. Horizon: N+1 knot points.

    Args:
        problem: the MPC.
        rho: TinyMPC's fixed ADMM penalty.
        settings: TinyMPC settings (abs_pri_tol, abs_dua_tol, max_iter, check_termination).
    """

    def __init__(self, problem: RateProblem, rho: float, **settings):
        import tinympc  # optional: the bench runs without it

        pr = problem
        self.problem, self.rho = pr, rho
        self.solver = tinympc.TinyMPC()
        with quiet_stdout():
            self.solver.setup(
                pr.A,
                pr.B,
                np.diag(pr.Q - rho),
                np.diag(pr.S - rho),
                pr.N + 1,
                rho=rho,
                x_min=np.where(np.isfinite(pr.xi_min), pr.xi_min, -1e17),
                x_max=np.where(np.isfinite(pr.xi_max), pr.xi_max, 1e17),
                **settings,
            )
        self._ext = self.solver._solver  # the pybind object: skips the wrapper's copies

    def step(self, xi0: np.ndarray, xi_ref: np.ndarray) -> np.ndarray:
        """w_0 (3,) for ξ₀ (13,) and ξ̄ (N+1, 13): set_x0 + set_x_ref + solve + read."""
        self.solver.set_x0(xi0)
        self.solver.set_x_ref(np.asfortranarray(xi_ref.T))
        self._ext.solve()
        return self._ext.solution.u[:, 0]

    @property
    def iterations(self) -> int:
        return int(self._ext.solution.iter)

    @property
    def solved(self) -> bool:
        return bool(self._ext.solution.solved)

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """The last solution: ξ (N+1, 13) and w (N, 3)."""
        sol = self._ext.solution
        return np.array(sol.x).T, np.array(sol.u).T

    def terminal(self) -> tuple[np.ndarray, np.ndarray]:
        """(P∞ − ρI, P∞): TinyMPC's effective terminal weight and linear-term matrix,
        by the same Riccati iteration its C++ cache runs."""
        pr, rho = self.problem, self.rho
        Q1, R1 = np.diag(pr.Q + rho), np.diag(pr.S + rho)
        A, B = pr.A, pr.B
        P = rho * np.eye(NXI)
        K_prev = np.zeros((NU, NXI))
        for _ in range(1000):
            K = np.linalg.solve(R1 + B.T @ P @ B, B.T @ P @ A)
            P_new = Q1 + A.T @ P @ (A - B @ K)
            if np.abs(K - K_prev).max() < 1e-5:
                P = P_new
                break
            K_prev, P = K, P_new
        return P - rho * np.eye(NXI), P


@contextlib.contextmanager
def quiet_stdout():
    """Send file descriptor 1 to /dev/null (TinyMPC's C++ prints on every solve)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)
