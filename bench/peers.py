"""Peer MPC implementations on the project's plant, for the benchmarks.

Two linear MPCs. :class:`RateProblem` is the controller's cost written the way
TinyMPC can express it. TinyMPC takes diagonal Q and R and no cross term, so the
force-rate cost goes in by augmenting the state with the last force and making
the force *change* the input:

    ξ_k = [x_k − x_eq; u_{k−1} − u_op] (13),   w_k = u_k − u_{k−1} (3),
    ξ_{k+1} = Ã ξ_k + B̃ w_k,   Ã = [[A_d, B_d], [0, I]],   B̃ = [B_d; I],
    cost  Σ_{k<N} (ξ_k − ξ̄_k)ᵀ diag(Q, R) (ξ_k − ξ̄_k) + w_kᵀ S w_k  + terminal.

That is the controller's cost (controller/qp.py lqr_terms) with R on u_{k−1}
instead of u_k (a constant shift; u_{N−1} is in the terminal cost), so Q, R, S
are the controller's own. The force box is a *state* box on ξ's last three
entries at stages 1..N (TinyMPC supports state boxes). The controller's soft
constraints (sway, workspace, velocity) are not in the peers' problem: none
binds in the benchmark's move, the force box does.

:class:`TrackingProblem` is the plain tracking MPC a TinyMPC user would write for
this plant: the 10 states, the force about its equilibrium value as the input,
the controller's Q and R (force weight), no force-rate cost, the force limits as
an input box and the sway limit as a state box:

    x_{k+1} = A_d x_k + B_d u_k,   u_k = force_k − u_op,
    cost  Σ_{k<N} (x_k − x̄_k)ᵀ Q (x_k − x̄_k) + u_kᵀ R u_k  + terminal.

Both problems track the same state reference (:func:`state_reference`).

Peers:
    * :class:`TinyMPCPeer` — TinyMPC 0.0.8 (fixed ρ, its own Riccati terminal cost),
      on either problem.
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

from controller.qp import lqr_terms
from controller.reference import ReferenceSamples
from controller.settings import ControllerSettings
from model import NU, NX, SWAY, Plant, PlantParams


def state_reference(plant: PlantParams, ref: ReferenceSamples) -> np.ndarray:
    """x̄ (N+1, 10) from the reference samples, with the controller's feed-forward.

    Like controller/end_effector_plan.py: the end-effector's position and velocity, the sway
    offset (l/g)·a and its rate (l/g)·jerk (signed by the configuration).
    """
    gain = plant.sign * plant.l / plant.g
    return np.hstack(
        [ref.position, ref.velocity, gain * ref.acceleration[:, :2], gain * ref.jerk[:, :2]]
    )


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
        """ξ̄ (N+1, 13): :func:`state_reference`, then the feed-forward force m·a;
        ξ̄_k's force part is the force of stage k−1."""
        u_ref = self.plant.total_mass * ref.acceleration
        return np.hstack([state_reference(self.plant, ref), np.vstack([u_ref[:1], u_ref[:-1]])])

    def force(self, w: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """The force (3,) N the solver's first input w_0 (3,) commands after u_prev (3,)."""
        return u_prev + w

    def qp_data(self) -> dict:
        """The QP as the peers take it: model A, B; diagonal stage weights Q on the
        state and R on the input (the true ones: TinyMPC's ρ correction is its own);
        DARE terminal weight P; boxes x_min, x_max on the state, u_min, u_max on the
        input (±inf where unbounded; None: no box)."""
        return dict(
            A=self.A,
            B=self.B,
            Q=self.Q,
            R=self.S,
            P=self.P,
            x_min=self.xi_min,
            x_max=self.xi_max,
            u_min=None,
            u_max=None,
        )


@dataclass(frozen=True)
class TrackingProblem:
    """The plain 10-state tracking MPC (see the module docstring). Shapes, N = horizon:

    Attributes:
        A (10, 10), B (10, 3): the plant's model, linearised and discretised at dt.
        Q (10,): diagonal stage weight on x (the controller's position, velocity,
            sway and sway-rate weights).
        R (3,): diagonal weight on u = force − u_op (the controller's force weight).
        P (10, 10): terminal weight, the DARE solution of (A, B, diag Q, diag R)
            (the sparse OSQP peer's; TinyMPC uses its own).
        x_min, x_max (10,): box on x_1..x_N: the sway offset x_AB, y_AB within
            ±l·sin(limits.sway_deg) each, the rest ±inf.
        u_min, u_max (3,): box on u: the force limits − u_op, N.
        N: horizon (stages).
        u_op (3,): the equilibrium force, N.
        plant: the model's parameters (for the reference's feed-forward).
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    N: int
    u_op: np.ndarray
    plant: PlantParams

    @classmethod
    def build(cls, plant: PlantParams, settings: ControllerSettings) -> TrackingProblem:
        """Raises ValueError if the controller's Q is not diagonal (plan.payload on)."""
        A, B = Plant(plant).discretize(settings.dt)
        _, _, _, _, _, Q, R, _ = lqr_terms(plant, settings)
        if np.count_nonzero(Q - np.diag(np.diag(Q))):
            raise ValueError(
                "TrackingProblem: TinyMPC takes a diagonal Q; build it with "
                "controller.plan.payload off (the end-effector-tracking weights)"
            )
        u_op = np.array([0.0, 0.0, plant.total_mass * plant.g])
        lim = settings.limits
        sway = plant.l * np.sin(np.radians(lim.sway_deg))
        x_max = np.full(NX, np.inf)
        x_max[SWAY] = sway
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        return cls(
            A,
            B,
            np.diag(Q).copy(),
            np.diag(R).copy(),
            0.5 * (P + P.T),
            -x_max,
            x_max,
            np.asarray(lim.force_min) - u_op,
            np.asarray(lim.force_max) - u_op,
            settings.horizon,
            u_op,
            plant,
        )

    def xi0(self, x: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """The QP's initial state: the plant's state x (10,) itself (u_prev unused)."""
        return x

    def xi_ref(self, ref: ReferenceSamples) -> np.ndarray:
        """x̄ (N+1, 10): :func:`state_reference` (no force reference: R is on u − u_op)."""
        return state_reference(self.plant, ref)

    def force(self, u: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        """The force (3,) N of the solver's first input u_0 (3,) (u_prev unused)."""
        return self.u_op + u

    def qp_data(self) -> dict:
        """As :meth:`RateProblem.qp_data`."""
        return dict(
            A=self.A,
            B=self.B,
            Q=self.Q,
            R=self.R,
            P=self.P,
            x_min=self.x_min,
            x_max=self.x_max,
            u_min=self.u_min,
            u_max=self.u_max,
        )


class SparseOSQPPeer:
    """OSQP's textbook sparse MPC of :class:`RateProblem` or :class:`TrackingProblem`.

    With n states and 3 inputs: variables z = [ξ_0 … ξ_N, w_0 … w_{N−1}]
    (n(N+1) + 3N). Rows: ξ_0 = ξ₀ and the dynamics as equalities, then one identity
    row per bounded entry of ξ_1..ξ_N, then of w_0..w_{N−1} (rows on unbounded
    entries cost iterations for nothing). Each step updates q (reference) and l, u
    (ξ₀) and solves warm-started.

    Args:
        problem: the MPC.
        settings: OSQP settings.
        terminal, terminal_linear: override the terminal weight (n, n) and the
            matrix T with linear term −T ξ̄_N (default both the problem's DARE
            matrix P); used to pose TinyMPC's exact problem in the agreement tests.
    """

    def __init__(
        self,
        problem: RateProblem | TrackingProblem,
        settings: dict,
        terminal: np.ndarray | None = None,
        terminal_linear: np.ndarray | None = None,
    ):
        N = problem.N
        self.problem = problem
        d = problem.qp_data()
        n = d["A"].shape[0]
        PT = d["P"] if terminal is None else terminal
        self._T = PT if terminal_linear is None else terminal_linear
        n_xi = n * (N + 1)
        self._n, self._n_xi = n, n_xi
        H = sp.block_diag(
            [
                sp.kron(sp.eye(N), sp.diags(d["Q"])),
                sp.csc_matrix(PT),
                sp.kron(sp.eye(N), sp.diags(d["R"])),
            ],
            format="csc",
        )
        Ax = sp.kron(sp.eye(N + 1), -sp.eye(n)) + sp.kron(sp.eye(N + 1, k=-1), d["A"])
        Bu = sp.kron(sp.vstack([sp.csc_matrix((1, N)), sp.eye(N)]), d["B"])
        rows, lo, hi = [sp.hstack([Ax, Bu])], [np.zeros(n_xi)], [np.zeros(n_xi)]
        for first, size, vmin, vmax in (
            (n, n, d["x_min"], d["x_max"]),
            (n_xi, NU, d["u_min"], d["u_max"]),
        ):
            if vmin is None:
                continue
            bounded = np.flatnonzero(np.isfinite(vmin) | np.isfinite(vmax))
            select = sp.kron(sp.eye(N), sp.eye(size, format="csr")[bounded])
            rows.append(
                sp.hstack(
                    [
                        sp.csc_matrix((select.shape[0], first)),
                        select,
                        sp.csc_matrix((select.shape[0], n_xi + NU * N - first - size * N)),
                    ]
                )
            )
            lo.append(np.tile(vmin[bounded], N))
            hi.append(np.tile(vmax[bounded], N))
        A = sp.vstack(rows, format="csc")
        self._l, self._u = np.concatenate(lo), np.concatenate(hi)
        self._q = np.zeros(H.shape[0])
        self._Qd = d["Q"]
        self.solver = osqp.OSQP()
        self.solver.setup(H, self._q, A, self._l, self._u, **settings)
        self.result = None

    def step(self, xi0: np.ndarray, xi_ref: np.ndarray) -> np.ndarray:
        """w_0 (3,) for ξ₀ (n,) and ξ̄ (N+1, n); ``result`` holds OSQP's result."""
        N, n = self.problem.N, self._n
        q = self._q
        q[: n * N] = -(xi_ref[:N] * self._Qd).ravel()
        q[n * N : self._n_xi] = -self._T @ xi_ref[N]
        self._l[:n] = -xi0
        self._u[:n] = -xi0
        self.solver.update(q=q, l=self._l, u=self._u)
        self.result = self.solver.solve(raise_error=False)
        return self.result.x[self._n_xi : self._n_xi + NU]

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """The last solution: ξ (N+1, n) and w (N, 3)."""
        z = self.result.x
        return z[: self._n_xi].reshape(-1, self._n), z[self._n_xi :].reshape(-1, NU)


class TinyMPCPeer:
    """TinyMPC 0.0.8 on :class:`RateProblem` or :class:`TrackingProblem`.

    TinyMPC solves Q + ρI and R + ρI where it is given Q and R (its Python setup adds
    ρ and its C++ cache adds it again; the ADMM's own ρ cancels one), so it is given
    Q − ρI and R − ρI (the Δu form's R is S). Its terminal cost is its own: the
    Riccati matrix P∞ of (Q + ρI, R + ρI), iterated to ‖ΔK‖ < 1e-5, entering as
    ½xᵀ(P∞ − ρI)x − x̄ᵀP∞x (:meth:`terminal`); it accepts no DARE matrix. Horizon:
    N+1 knot points.

    Args:
        problem: the MPC.
        rho: TinyMPC's fixed ADMM penalty.
        settings: TinyMPC settings (abs_pri_tol, abs_dua_tol, max_iter, check_termination).
    """

    def __init__(
        self, problem: RateProblem | TrackingProblem, rho: float, direct: bool = False, **settings
    ):
        import tinympc  # optional: the bench runs without it

        self.problem, self.rho = problem, rho
        data = problem.qp_data()
        self._A, self._B, self._Q, self._R = data["A"], data["B"], data["Q"], data["R"]
        boxes = {
            k: np.clip(v, -1e17, 1e17)  # TinyMPC's own "infinity"
            for k in ("x_min", "x_max", "u_min", "u_max")
            if (v := data[k]) is not None
        }
        self.solver = tinympc.TinyMPC()
        with quiet_stdout():
            self.solver.setup(
                self._A,
                self._B,
                np.diag(self._Q - rho),
                np.diag(self._R - rho),
                problem.N + 1,
                rho=rho,
                **boxes,
                **settings,
            )
        self._ext = self.solver._solver  # the pybind object: skips the wrapper's copies
        # direct: set_x0 and set_x_ref on the pybind object too (the wrapper checks shapes
        # and copies the reference): TinyMPC at its fastest from Python
        self._setter = self._ext if direct else self.solver

    def step(self, xi0: np.ndarray, xi_ref: np.ndarray) -> np.ndarray:
        """The first input (3,) for the initial state (n,) and the state reference
        (N+1, n): set_x0 + set_x_ref + solve + read."""
        self._setter.set_x0(xi0)
        self._setter.set_x_ref(np.asfortranarray(xi_ref.T))
        self._ext.solve()
        return self._ext.solution.u[:, 0]

    @property
    def iterations(self) -> int:
        return int(self._ext.solution.iter)

    @property
    def solved(self) -> bool:
        return bool(self._ext.solution.solved)

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """The last solution: states (N+1, n) and inputs (N, 3)."""
        sol = self._ext.solution
        return np.array(sol.x).T, np.array(sol.u).T

    def terminal(self) -> tuple[np.ndarray, np.ndarray]:
        """(P∞ − ρI, P∞): TinyMPC's effective terminal weight and linear-term matrix,
        by the same Riccati iteration its C++ cache runs."""
        rho, A, B = self.rho, self._A, self._B
        Q1, R1 = np.diag(self._Q + rho), np.diag(self._R + rho)
        eye = np.eye(A.shape[0])
        P = rho * eye
        K_prev = np.zeros((B.shape[1], A.shape[0]))
        for _ in range(1000):
            K = np.linalg.solve(R1 + B.T @ P @ B, B.T @ P @ A)
            P_new = Q1 + A.T @ P @ (A - B @ K)
            if np.abs(K - K_prev).max() < 1e-5:
                P = P_new
                break
            K_prev, P = K, P_new
        return P - rho * eye, P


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
