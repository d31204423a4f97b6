"""The MPC's quadratic program: an exact feed-forward plus a QP for the constraints.

Why this shape (and not OSQP's textbook sparse MPC, ten times slower: bench/results.md):

* The augmented state ``ξ = [x; u_prev − u_op]`` (13) carries the last force, so
  the force-rate cost is a state cost. The terminal cost ``P`` is the DARE's, and
  that DARE's gain ``K`` pre-stabilises the prediction: ``w_k = −K ξ_k + v_k``.
  Then the quadratic part of the cost is exactly ``ξ₀ᵀPξ₀ + Σ v_kᵀ (R̃ + B̃ᵀPB̃) v_k``:
  a *diagonal* Hessian in ``v``, and a linear term that depends on the reference
  only (its ξ₀ part vanishes). Both facts are tested in tests/controller/test_qp.py.
* So the unconstrained optimum ``v_ff = −q / diag(H)`` is closed-form and exact at
  every stage. The QP only computes the constraints' correction ``δv = M δb`` on
  a move-blocked grid (``correction_blocks`` blocks growing from one stage):
  ``min ½ δbᵀ(MᵀHM)δb + slack terms`` subject to the constraints shifted by the
  feed-forward. Its ``q`` is constant; each step only ``l`` and ``u`` change.
  When nothing binds, ``δb = 0`` is optimal: the step checks that every row holds
  there and then does not call OSQP.
* Condensing removes the 10·N dynamics rows; the prediction under ``Φ = Ã − B̃K``
  is stable, so the dense rows stay well scaled even for the inverted pole.
* Force limits (hard) hold on each block's first stage (the applied force's stage
  among them; a hard row inside a block could make the QP infeasible). Soft
  constraints (sway, workspace, velocity) hold on every ``soft_stride``-th stage
  and the last, normalised by their limit and relaxed by one slack per such
  stage with a heavy quadratic penalty, so the QP is always feasible. An exact
  (L1) penalty was tried first: with it ADMM needed 1 000–10 000 iterations
  whenever a soft row bound, against about 50 with the quadratic one. The price:
  a binding limit is exceeded by about multiplier / weight (a fraction of a
  percent of the limit at the default weight) instead of not at all.
* The sway cone is approximated by the octagon inscribed in it: the allowed sway
  is 92.4 % of the limit in the worst direction and never more than the limit.
* The sparsity pattern is structural (causality, and which axis an input moves),
  so a re-tune rewrites values in place.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from controller.plant_models import AnyPlant, HoistModel, PoleModel, plant_model
from controller.settings import ControllerSettings
from model import NU, NX, SWAY

INF = 1e30  # OSQP's infinity
NXI = NX + NU  # the augmented state ξ = [x; u_prev − u_op]
#: What each constraint row bounds; ``CondensedQP.row_kind`` indexes this.
ROW_KINDS = ("force", "sway", "workspace", "velocity")
OCTAGON = np.array([[np.cos(i * np.pi / 4), np.sin(i * np.pi / 4)] for i in range(8)])
OCTAGON_APOTHEM = np.cos(np.pi / 8)


def lqr_terms(plant: AnyPlant, settings: ControllerSettings):
    """The augmented discrete model of a plant (controller.plant_models.plant_model's),
    its DARE solution and gain.

    Returns:
        (A_aug (13,13), B_aug (13,3), P (13,13), K (3,13), H0 (3,3), Q (10,10), R (3,3), S (3,3))
    """
    linear = plant_model(plant).linear
    Ad, Bd = linear.discretize(settings.dt)
    w = settings.weights
    Q = np.diag([*w.position, *w.velocity, w.sway, w.sway, w.sway_rate, w.sway_rate])
    if settings.plan.payload:
        # Position and velocity weights on the payload, the flat output: unlike the
        # end-effector's position it has no zeros, so the feedback on it is not held
        # to the inverted pole's time constant (the mirror of its non-minimum-phase zero).
        T = linear.payload_map
        Q = T.T @ Q @ T
    R = w.force * np.eye(NU)
    S = w.force_rate * np.eye(NU)
    A_aug = np.zeros((NXI, NXI))
    A_aug[:NX, :NX] = Ad
    B_aug = np.vstack([Bd, np.eye(NU)])
    N_cross = np.vstack([np.zeros((NX, NU)), -S])
    try:
        P = scipy.linalg.solve_discrete_are(
            A_aug, B_aug, scipy.linalg.block_diag(Q, S), R + S, s=N_cross
        )
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(
            f"controller.weights {w}: the terminal cost's Riccati equation has no finite "
            f"solution with these weights ({exc}); keep them within a few decades of the "
            "shipped ones"
        ) from None
    P = 0.5 * (P + P.T)
    H0 = R + S + B_aug.T @ P @ B_aug
    K = np.linalg.solve(H0, B_aug.T @ P @ A_aug + N_cross.T)
    return A_aug, B_aug, P, K, H0, Q, R, S


def block_lengths(horizon: int, blocks: int) -> list[int]:
    """Stage counts of the correction's blocks: growing geometrically from 1, summing to horizon."""
    edges = sorted({0, horizon} | {round(horizon ** (i / blocks)) for i in range(blocks)})
    while len(edges) - 1 > blocks:
        del edges[-2]  # merge the last two blocks
    return [b - a for a, b in itertools.pairwise(edges)]


class CondensedQP:
    """The QP's matrices for one plant and settings, and the maps that update its vectors.

    Shapes, with N = horizon, nb = 3·blocks, ns = soft stages, m = rows:

    Attributes:
        K (3, 13), P_dare (13, 13), H0 (3, 3): gain, terminal cost, per-stage Hessian.
        hess_diag (3N,): diag of the condensed Hessian in v (it is diagonal).
        F_ref (3N, n_ref), F_xi (3N, 13): q_v = F_ref r̄ + F_xi ξ₀ (F_xi is zero
            up to rounding; kept for the test that shows it).
        E_xi (13(N+1), 13), E_v (13(N+1), 3N): the prediction ξ̄ = E_xi ξ₀ + E_v v.
        M (3N, nb): the move-blocking map δv = M δb.
        P (nb+ns, nb+ns), q (nb+ns,), A (m, nb+ns) sparse; l0, u0 (m,): the QP.
        G (m, 13 + 3N) = [G_xi G_v]: the rows' bounds shift by −(G_xi ξ₀ + G_v v_ff).
        plan_index, plan_coef (m, 2): each row's value on a planned trajectory (its
            stage's state or force, for the MPC about a plan) is
            Σ plan_coef[i]·S[plan_index[i]] with S the window's stages [x*; u* − u_op]
            (N+1, 13) flattened: a gather, at most two entries a row.
        FF (3N, n_ref): the feed-forward v_ff = FF r̄ (= −F_ref r̄ / diag H).
        force_min, force_max (3,): the input's hard bounds (the model's ``input_bounds``:
            the force limits, N; the crane's winch also held to its rope's tension floor).
        u_op (3,): the force at equilibrium, N.
        model: the plant's model it was built on (controller.plant_models).
    """

    def __init__(self, plant: AnyPlant, settings: ControllerSettings):
        N = settings.horizon
        self.N = N
        self.model = plant_model(plant)
        self.settings = settings
        A_aug, B_aug, P, K, H0, Q, R, S = lqr_terms(self.model, settings)
        self.K, self.P_dare, self.H0 = K, P, H0
        self.u_op = self.model.linear.u_op.copy()
        Phi = A_aug - B_aug @ K

        E_xi = np.zeros((NXI * (N + 1), NXI))
        E_v = np.zeros((NXI * (N + 1), NU * N))
        power = np.eye(NXI)
        for k in range(N + 1):
            E_xi[NXI * k : NXI * (k + 1)] = power
            power = Phi @ power
        for k in range(1, N + 1):
            E_v[NXI * k : NXI * (k + 1)] = Phi @ E_v[NXI * (k - 1) : NXI * k]
            E_v[NXI * k : NXI * (k + 1), NU * (k - 1) : NU * k] = B_aug
        K_blk = np.kron(np.eye(N), K)
        W_xi = -K_blk @ E_xi[: NXI * N]
        W_v = -K_blk @ E_v[: NXI * N] + np.eye(NU * N)
        self.E_xi, self.E_v = E_xi, E_v
        self.W_xi, self.W_v = W_xi, W_v
        self._change_maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # change_maps'

        self._build_cost(N, Q, R, S, P, E_xi, E_v, W_xi, W_v)
        lengths = block_lengths(N, settings.correction_blocks)
        stage_block = np.repeat(np.arange(len(lengths)), lengths)
        self.M = np.kron(_blocking(stage_block), np.eye(NU))
        self._build_constraints(N, E_xi, E_v, W_xi, W_v, stage_block)

    # -- cost ---------------------------------------------------------------------
    def _build_cost(self, N, Q, R, S, P, E_xi, E_v, W_xi, W_v) -> None:
        n_ref = NX * (N + 1) + NU * N
        nv = NU * N
        hess = np.zeros((nv, nv))
        F_xi = np.zeros((nv, NXI))
        F_ref = np.zeros((nv, n_ref))

        def add(Av, Axi, Aref, W):
            AvW = Av.T @ W
            hess[:] += 2.0 * AvW @ Av
            F_xi[:] += 2.0 * AvW @ Axi
            F_ref[:] += 2.0 * AvW @ Aref

        u_ref0 = NX * (N + 1)
        for k in range(N):
            xs = slice(NXI * k, NXI * k + NX)
            ref_x = np.zeros((NX, n_ref))
            ref_x[:, NX * k : NX * (k + 1)] = -np.eye(NX)
            add(E_v[xs], E_xi[xs], ref_x, Q)  # state error
            ws = slice(NU * k, NU * (k + 1))
            ref_u = np.zeros((NU, n_ref))
            ref_u[:, u_ref0 + NU * k : u_ref0 + NU * (k + 1)] = -np.eye(NU)
            add(W_v[ws], W_xi[ws], ref_u, R)  # force error from the feed-forward force
            prev = slice(NXI * k + NX, NXI * (k + 1))
            add(W_v[ws] - E_v[prev], W_xi[ws] - E_xi[prev], np.zeros((NU, n_ref)), S)  # rate
        term = slice(NXI * N, NXI * (N + 1))
        ref_t = np.zeros((NXI, n_ref))
        ref_t[:NX, NX * N : NX * (N + 1)] = -np.eye(NX)
        ref_t[NX:, u_ref0 + NU * (N - 1) :] = -np.eye(NU)
        add(E_v[term], E_xi[term], ref_t, P)

        self.n_ref = n_ref
        self.hessian_condensed = hess
        self.F_xi, self.F_ref = F_xi, F_ref
        self.hess_diag = np.tile(2.0 * np.diag(self.H0), N)
        self.FF = -F_ref / self.hess_diag[:, None]  # v_ff = FF r̄

    # -- constraints --------------------------------------------------------------
    def _build_constraints(self, N, E_xi, E_v, W_xi, W_v, stage_block) -> None:
        lim = self.settings.limits
        stride = lim.soft_stride
        soft_stages = sorted(set(range(stride, N + 1, stride)) | {N})
        # Hard force rows at each block's first stage, where the block's own free
        # correction can always meet them: the QP stays feasible.
        force_stages = sorted({int(k) for k in np.flatnonzero(np.diff(stage_block, prepend=-1))})
        n_soft = len(soft_stages)
        nb = self.M.shape[1]
        self.soft_stages, self.force_stages = soft_stages, force_stages
        self.nv, self.nb, self.n_soft = NU * N, nb, n_soft

        length = self.model.linear.sway_length
        sway_bound = length * np.sin(np.radians(lim.sway_deg)) * OCTAGON_APOTHEM
        ws_lo, ws_hi = self.model.travel(lim)
        ws_scale = 0.5 * (ws_hi - ws_lo)
        v_max = np.asarray(lim.velocity_max)
        soft_rows = []  # (kind, coefficients on ξ_k (13,), axes touched, upper bound)
        for d in OCTAGON:
            c = np.zeros(NXI)
            c[SWAY] = d / sway_bound
            soft_rows.append(("sway", c, [a for a in range(2) if abs(d[a]) > 1e-12], 1.0))
        for a in range(3):
            for sign in (1.0, -1.0):
                c = np.zeros(NXI)
                c[a] = sign / ws_scale[a]
                bound = ws_hi[a] if sign > 0 else -ws_lo[a]
                soft_rows.append(("workspace", c, [a], bound / ws_scale[a]))
                c = np.zeros(NXI)
                c[3 + a] = sign / v_max[a]
                soft_rows.append(("velocity", c, [a], 1.0))

        block_axis = np.tile(np.arange(NU), nb // NU)
        first_stage = np.array([np.flatnonzero(stage_block == b)[0] for b in range(nb // NU)])
        block_start = np.repeat(first_stage, NU)
        rows_v, masks, G, C_rows, lower, upper, kinds = [], [], [], [], [], [], []
        plan_entries = []  # per row: (index into the window's stages (N+1, 13), coefficient)
        self.force_min, self.force_max = self.model.input_bounds(lim)
        du_lo = self.force_min - self.u_op
        du_hi = self.force_max - self.u_op
        for k in force_stages:
            for a in range(NU):
                i = NU * k + a
                rows_v.append(W_v[i])
                masks.append((block_start <= k) & (block_axis == a))
                G.append(np.concatenate([W_xi[i], W_v[i]]))
                C_rows.append(np.eye(NXI)[NX + a])
                lower.append(du_lo[a])
                upper.append(du_hi[a])
                kinds.append("force")
                plan_entries.append([(NXI * k + NX + a, 1.0)])
        for k in soft_stages:
            block = slice(NXI * k, NXI * (k + 1))
            for kind, c, axes, ub in soft_rows:
                row = c @ E_v[block]
                rows_v.append(row)
                masks.append((block_start < k) & np.isin(block_axis, axes))
                G.append(np.concatenate([c @ E_xi[block], row]))
                C_rows.append(c)
                lower.append(-INF)
                upper.append(ub)
                kinds.append(kind)
                plan_entries.append([(NXI * k + j, c[j]) for j in np.flatnonzero(c[:NX])])
        rows_b = np.array(rows_v) @ self.M
        mask = np.array(masks)
        outside = np.abs(rows_b[~mask]).max(initial=0.0) / np.abs(rows_b).max()
        if not outside <= 1e-9:  # the LQR's closed loop carries a block past its stages
            raise ValueError(
                f"controller.weights {self.settings.weights}: the constraints' rows are not "
                f"block-sparse with these weights (fill-in {outside:.1e} of the largest entry, "
                "at most 1e-9); keep them within a few decades of the shipped ones"
            )
        n_rows = rows_b.shape[0]
        soft_index = [
            soft_stages.index(k) if kind != "force" else -1
            for kind, k in zip(
                kinds,
                [s for s in force_stages for _ in range(NU)]
                + [s for s in soft_stages for _ in soft_rows],
                strict=True,
            )
        ]
        r_idx, c_idx = np.nonzero(mask)
        data = [rows_b[r_idx, c_idx]]
        rr, cc = [r_idx], [c_idx]
        soft_r = np.array([i for i, j in enumerate(soft_index) if j >= 0])
        rr.append(soft_r)
        cc.append(nb + np.array([soft_index[i] for i in soft_r]))
        data.append(-np.ones(len(soft_r)))
        shape = (n_rows, nb + n_soft)
        self.A = sp.csc_matrix(
            (np.concatenate(data), (np.concatenate(rr), np.concatenate(cc))), shape=shape
        )
        self.A.sort_indices()
        padded = [entries + [(0, 0.0)] * (2 - len(entries)) for entries in plan_entries]
        self.plan_index = np.array([[i for i, _ in row] for row in padded])
        self.plan_coef = np.array([[c for _, c in row] for row in padded])
        self.G = np.array(G)
        self.C_rows = np.array(C_rows)  # (m, 13): each row's coefficients on [x; u − u_op]
        self.G_xi = np.ascontiguousarray(self.G[:, :NXI])
        self.G_v = np.ascontiguousarray(self.G[:, NXI:])
        self.l0 = np.array(lower)
        self.u0 = np.array(upper)
        kinds = np.array(kinds)
        self.row_kind = np.array([ROW_KINDS.index(k) for k in kinds])  # (m,)

        # Cost, normalised so the blocked Hessian's mean diagonal is 1 (better ADMM scaling).
        hess_b = self.M.T @ (self.hess_diag[:, None] * self.M)
        scale = float(np.mean(np.diag(hess_b)))
        slack = np.full(n_soft, self.settings.weights.slack / scale)
        self.P = sp.csc_matrix(sp.diags(np.concatenate([np.diag(hess_b) / scale, slack])))
        self.q = np.zeros(nb + n_soft)  # the feed-forward is optimal: no linear term left
        self.y_rest = np.zeros(n_rows)  # the duals when nothing binds

    # -- per-step helpers -----------------------------------------------------------
    def change_maps(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """The maps of the predicted stage inputs' changes from the first, w_i − w_0 for
        i = 1…m (m < N), stacked (3m,): (from ξ₀ (3m, 13), from the first m + 1 stages'
        v (3m, 3(m+1))); the forces the step plans for the m periods after its own, less
        its own (w_k = −K ξ_k + v_k, causal: v after stage m does not reach them)."""
        maps = self._change_maps.get(m)
        if maps is None:
            rows = slice(0, NU * (m + 1))
            first = np.tile(np.eye(NU), (m, 1))  # w_0 for each of the m
            pick = np.hstack([-first, np.eye(NU * m)])  # (3m, 3(m+1)): w_i − w_0
            maps = self._change_maps[m] = (pick @ self.W_xi[rows], pick @ self.W_v[rows, rows])
        return maps

    def predict(self, xi0: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Predicted augmented states (N+1, 13) for ξ₀ (13,) and v (3N,)."""
        return (self.E_xi @ xi0 + self.E_v @ v).reshape(self.N + 1, NXI)


@functools.lru_cache(maxsize=16)
def condensed_qp(model: PoleModel | HoistModel, settings: ControllerSettings) -> CondensedQP:
    """The CondensedQP of a model and settings, built once (a few hundred ms) and shared:
    a QP is never written to after it is built. A crane's rope that goes back to a length
    it had, or a re-tune back to earlier settings, costs no rebuild. Its arrays are made
    read-only, so a write would raise rather than change another controller's QP."""
    qp = CondensedQP(model, settings)
    for value in vars(qp).values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return qp


def _blocking(stage_block: np.ndarray) -> np.ndarray:
    """(N, blocks) 0/1 matrix: stage k uses block stage_block[k]."""
    M = np.zeros((stage_block.size, stage_block.max() + 1))
    M[np.arange(stage_block.size), stage_block] = 1.0
    return M
