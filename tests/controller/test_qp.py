"""The condensed QP against independent derivations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from scipy.signal import cont2discrete

from controller import ControllerSettings, Weights
from controller.qp import CondensedQP, block_lengths, lqr_terms
from model import NU, NX, POS, SWAY, SWAY_RATE, VEL, PlantParams

PLANTS = [PlantParams(), PlantParams(m_e=10, m_s=5, l=1.0, configuration="hanging")]


@pytest.mark.parametrize("plant", PLANTS, ids=["inverted", "hanging"])
@pytest.mark.parametrize(
    "weights", [Weights(), Weights(position=(5, 50, 500), sway=0.0, force_rate=1.0)]
)
def test_condensed_hessian_is_diagonal_and_the_free_term_vanishes(plant, weights):
    qp = CondensedQP(plant, replace(ControllerSettings(), weights=weights))
    H = qp.hessian_condensed
    assert np.abs(H - np.diag(qp.hess_diag)).max() < 1e-9 * np.abs(H).max()
    assert np.abs(qp.F_xi).max() < 1e-7 * np.abs(qp.F_ref).max()


def test_feed_forward_equals_the_unconstrained_sparse_mpc_solution():
    plant = PlantParams()
    settings = ControllerSettings()
    qp = CondensedQP(plant, settings)
    rng = np.random.default_rng(1)
    N = settings.horizon
    x0 = rng.normal(0, 0.02, 10)
    du_prev = rng.normal(0, 1.0, 3)
    x_ref = rng.normal(0, 0.05, (N + 1, 10))
    u_ref = rng.normal(0, 1.0, (N, 3))
    v_ff = -(qp.F_ref @ np.concatenate([x_ref.ravel(), u_ref.ravel()])) / qp.hess_diag
    xi = np.r_[x0, du_prev]
    w0 = -qp.K @ xi + v_ff[:3]

    # Independent: a dense least-squares in the inputs w_0..w_{N-1} of the open-loop model.
    A_aug, B_aug, P, _, _, Q, R, S = lqr_terms(plant, settings)
    rows, rhs = [], []
    n = 3 * N

    def add(M_w, c, W):
        L = np.linalg.cholesky(W + 1e-300 * np.eye(W.shape[0]))
        rows.append(L.T @ M_w)
        rhs.append(-(L.T @ c))

    Xw = np.zeros((13, n))
    Xc = xi.copy()
    for k in range(N):
        Wk = np.zeros((3, n))
        Wk[:, 3 * k : 3 * k + 3] = np.eye(3)
        add(Xw[:10], Xc[:10] - x_ref[k], Q)
        add(Wk, -u_ref[k], R)
        add(Wk - Xw[10:], -Xc[10:], S)
        Xw = A_aug @ Xw + B_aug @ Wk
        Xc = A_aug @ Xc
    add(Xw, Xc - np.r_[x_ref[N], u_ref[N - 1]], P)
    w = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    np.testing.assert_allclose(w0, w[:3], rtol=1e-6, atol=1e-8)


def test_constrained_solution_respects_every_row():
    plant = PlantParams()
    settings = ControllerSettings()
    qp = CondensedQP(plant, settings)
    x0 = np.zeros(NX)
    x0[SWAY] = (0.4, 0.0)  # a big tilt: the LQR alone would ask for more than the limit
    v_ff = np.zeros(qp.nv)
    shift = qp.G @ np.concatenate([np.r_[x0, np.zeros(3)], v_ff])
    solver = osqp.OSQP()
    solver.setup(
        qp.P,
        qp.q,
        qp.A,
        qp.l0 - shift,
        qp.u0 - shift,
        verbose=False,
        eps_abs=1e-7,
        eps_rel=1e-7,
        max_iter=200000,
        polishing=True,
    )
    res = solver.solve(raise_error=False)
    assert res.info.status == "solved"
    z = res.x
    Az = qp.A @ z
    assert np.all(Az >= qp.l0 - shift - 1e-5) and np.all(Az <= qp.u0 - shift + 1e-5)
    v = v_ff + qp.M @ z[: qp.nb]
    xi0 = np.r_[x0, np.zeros(3)]
    u0 = qp.u_op - qp.K @ xi0 + v[:3]
    lim = settings.limits
    assert np.all(u0 >= np.array(lim.force_min) - 1e-4) and np.all(
        u0 <= np.array(lim.force_max) + 1e-4
    )
    assert np.abs((qp.u_op - qp.K @ xi0)[0]) > lim.force_max[0]
    assert min(abs(u0[0] - lim.force_max[0]), abs(u0[0] - lim.force_min[0])) < 1e-3


def test_block_lengths_cover_the_horizon_and_grow():
    for N, B in [(40, 10), (40, 40), (7, 3), (1, 1), (100, 12)]:
        lengths = block_lengths(N, B)
        assert sum(lengths) == N and lengths[0] == 1 and len(lengths) <= B


def hand_linearised(plant: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """(A (10,10), B (10,3)) at rest, derived by hand from the Lagrangian with B_z's offset
    second order: per horizontal axis m_e·a + m_s·(a + p̈) = u and a + p̈ = s·g·p/l (a the
    end-effector's acceleration, p its sway offset, s = ±1), and (m_e+m_s)·z̈ = δu_z."""
    m_e, m_s, g, s, length = plant.m_e, plant.m_s, plant.g, plant.sign, plant.l
    A, B = np.zeros((NX, NX)), np.zeros((NX, NU))
    A[POS, VEL] = np.eye(3)
    A[SWAY, SWAY_RATE] = np.eye(2)
    vel, offset, rate = range(NX)[VEL], range(NX)[SWAY], range(NX)[SWAY_RATE]
    for axis in (0, 1):
        A[vel[axis], offset[axis]] = -s * m_s * g / (m_e * length)
        A[rate[axis], offset[axis]] = s * g / length * (1 + m_s / m_e)
        B[vel[axis], axis] = 1 / m_e
        B[rate[axis], axis] = -1 / m_e
    B[vel[2], 2] = 1 / (m_e + m_s)
    return A, B


@pytest.mark.parametrize("plant", PLANTS, ids=["inverted", "hanging"])
def test_the_augmented_model_is_the_hand_derived_plant_held_over_a_step(plant):
    """ξ = [x; u_prev]: x from scipy's zero-order hold of the hand-derived linear plant, the
    applied force kept as the next u_prev."""
    settings = ControllerSettings()
    A_aug, B_aug, *_ = lqr_terms(plant, settings)
    A, B = hand_linearised(plant)
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(NX), np.zeros((NX, NU))), settings.dt, "zoh")
    np.testing.assert_allclose(A_aug[:NX, :NX], Ad, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(B_aug[:NX], Bd, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(A_aug[:, NX:], 0.0)
    np.testing.assert_array_equal(A_aug[NX:], 0.0)
    np.testing.assert_array_equal(B_aug[NX:], np.eye(NU))
    assert sp.issparse(CondensedQP(plant, settings).A)


@pytest.mark.parametrize("plant", PLANTS, ids=["inverted", "hanging"])
def test_the_terminal_cost_and_gain_are_the_limit_of_the_riccati_recursion(plant):
    """P and K against value iteration (not a DARE solver) of the stage cost
    x'Qx + u'Ru + (u − u_prev)'S(u − u_prev) on ξ = [x; u_prev]: P ← Q̃ + A'PA −
    (A'PB + N)(R̃ + B'PB)⁻¹(B'PA + N') from P = 0, until it stops changing."""
    A, B, P, K, H0, Q, R, S = lqr_terms(plant, ControllerSettings())
    Qt = np.block([[Q, np.zeros((NX, NU))], [np.zeros((NU, NX)), S]])
    Rt, N = R + S, np.vstack([np.zeros((NX, NU)), -S])
    X = np.zeros_like(A)
    for _ in range(200000):
        G = np.linalg.solve(Rt + B.T @ X @ B, B.T @ X @ A + N.T)
        X_next = Qt + A.T @ X @ A - (A.T @ X @ B + N) @ G
        X_next = 0.5 * (X_next + X_next.T)
        if np.abs(X_next - X).max() <= 1e-13 * np.abs(X_next).max():
            break
        X = X_next
    else:
        pytest.fail("the Riccati recursion did not converge")
    np.testing.assert_allclose(P, X_next, rtol=1e-7, atol=1e-9 * np.abs(P).max())
    np.testing.assert_allclose(K, G, rtol=1e-7, atol=1e-9 * np.abs(K).max())
    np.testing.assert_allclose(H0, Rt + B.T @ X_next @ B, rtol=1e-7, atol=1e-9 * np.abs(H0).max())
    assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 1.0
