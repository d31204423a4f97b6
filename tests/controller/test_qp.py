"""The condensed QP against independent derivations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from controller import ControllerSettings, Weights
from controller.qp import CondensedQP, block_lengths, lqr_terms
from model import NX, SWAY, Plant, PlantParams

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
    res = solver.solve()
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


def test_discrete_model_matches_the_plant():
    plant = PlantParams()
    A_aug, B_aug, *_ = lqr_terms(plant, ControllerSettings())
    Ad, Bd = Plant(plant).discretize(ControllerSettings().dt)
    np.testing.assert_array_equal(A_aug[:10, :10], Ad)
    np.testing.assert_array_equal(B_aug[:10], Bd)
    assert sp.issparse(CondensedQP(plant, ControllerSettings()).A)
