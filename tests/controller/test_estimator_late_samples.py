"""The filter with late, multi-rate samples against a textbook Kalman filter written here.

The reference keeps every period's force and samples and, at each step, runs the plain
time-varying filter (P⁻ = A P A' + Q, K = P⁻C'(C P⁻ C' + R)⁻¹) over the whole history
from the first period, each sample in the period it was measured in: no replay window,
no memo of the covariance. The estimator under test buffers and replays, and memoises
the covariance's cycle; both must give the same estimate and covariance at every step,
under the crane camera's pattern (25 Hz, 40 ms late) on a crane controlled at 200 Hz
(a sample every 8th period, 8 periods late: a long replay and cycle), with dropouts,
and after a push that opens the covariance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.estimator import FLOOR_STD, JUMP_VARIANCE, DisturbanceEstimator
from model import NX
from model.sensors import CHANNELS, Sample
from tests.helpers import config

ND = 5


class TextbookFilter:
    """The plain filter over the whole history (``history``: per period, the force
    that led to it and the samples measured in it)."""

    def __init__(
        self, est: DisturbanceEstimator, length: float, camera_std_deg: float, gate: float
    ):
        self.A, self.B, self.Q, self.u_op = est.A, est.B, est.Q, est.u_op
        self.P0 = est.P0
        self.R = {
            "position": np.full(3, FLOOR_STD["position"] ** 2 + (1e-5) ** 2 / 12),
            "velocity": np.full(3, FLOOR_STD["velocity"] ** 2 + (1e-3) ** 2),
            "sway": np.full(
                2, FLOOR_STD["sway"] ** 2 + (length * math.radians(camera_std_deg)) ** 2
            ),
        }
        self.gate = gate

    def run(self, z0, history):
        z, P = np.r_[z0, np.zeros(ND)], self.P0.copy()
        for k, (u, samples) in enumerate(history):
            if k:
                z = self.A @ z + self.B @ (u - self.u_op)
                P = self.A @ P @ self.A.T + self.Q
            if samples:
                C = np.vstack([np.eye(NX + ND)[CHANNELS[s.channel]] for s in samples])
                R = np.diag(np.concatenate([self.R[s.channel] for s in samples]))
                y = np.concatenate([s.values for s in samples])
                S = C @ P @ C.T + R
                beyond = np.abs(y - C @ z) > self.gate * np.sqrt(np.diag(S))
                if beyond.any():
                    P = P.copy()
                    rows = np.concatenate(
                        [np.arange(NX + ND)[CHANNELS[s.channel]] for s in samples]
                    )
                    if beyond[rows >= 6].any():  # the sway's: the sphere moved
                        P[6:NX, 6:NX] += np.diag(JUMP_VARIANCE[6:])
                    if beyond[rows < 6].any():  # the end-effector's: the sphere stayed
                        for axis in range(3):  # p, v by δ; the sway's x, y by −δ
                            for k in (axis, 3 + axis):
                                e = np.zeros(NX)
                                e[k] = 1.0
                                if axis < 2:
                                    e[6 + axis + (2 if k >= 3 else 0)] = -1.0
                                P[:NX, :NX] += JUMP_VARIANCE[k] * np.outer(e, e)
                    P[:NX, NX:] = P[NX:, :NX] = 0.0
                    S = C @ P @ C.T + R
                K = P @ C.T @ np.linalg.inv(S)
                z = z + K @ (y - C @ z)
                P = (np.eye(NX + ND) - K @ C) @ P
        return z, P


def _camera_run(
    steps: int, dropout: float, push_at: int | None, seed: int = 3, pushed: str = "sway_rate"
):
    """The estimator and the textbook filter fed the same samples of a linear crane:
    position and velocity each period, the sway every 8th period arriving 8 later."""
    # the default process noise: the crane's own (six times more) takes a 0.3 m/s push
    # within its gate, and its covariance takes longer to settle on the camera's cycle
    cfg = config(
        "hanging.yaml",
        [
            "sensors.preset=crane_camera",
            "controller.dt=0.005",
            "controller.estimator.model_std=1e-4",
        ],
    )
    dt, length = cfg.controller.dt, cfg.plant.l
    est = DisturbanceEstimator(cfg.plant, cfg.controller, cfg.sensors)
    ref = TextbookFilter(est, length, 0.1, cfg.controller.estimator.jump_gate)
    rng = np.random.default_rng(seed)
    lag = round(0.04 / dt)
    x = np.zeros(NX + ND)
    x[CHANNELS["sway"]] = [0.02, -0.01]
    x[NX:] = [0.3, -0.2, 0.0, 0.05, 0.0]  # the disturbances the filter must find
    est.reset(np.zeros(NX))
    applied, measured, late = [], [], {}  # per period: the force that led to it, samples
    worst_z = worst_P = 0.0
    slots = []  # after each period: the memo's next recent posterior's slot, its nodes
    u = est.u_op
    for k in range(steps):
        if k:
            x = est.A @ x + est.B @ (u - est.u_op)
            if k == push_at:
                x[CHANNELS[pushed]] += 0.3  # the sphere's push, or the end-effector's:
                if pushed == "velocity":  # the sphere stays, so its offset's rate is −δ
                    x[CHANNELS["sway_rate"]] -= 0.3
        t = k * dt
        arrived = [
            Sample("position", t, tuple(x[CHANNELS["position"]] + rng.normal(0, 1e-4, 3))),
            Sample("velocity", t, tuple(x[CHANNELS["velocity"]] + rng.normal(0, 1e-3, 3))),
        ]
        if k % 8 == 0 and rng.random() >= dropout:
            offsets = x[CHANNELS["sway"]] + rng.normal(0, length * math.radians(0.1), 2)
            late[k + lag] = Sample("sway", t, tuple(offsets))
        if k in late:
            arrived.append(late.pop(k))
        applied.append(u)
        measured.append([])
        for s in arrived:
            measured[round(s.t / dt)].append(s)
        z = est.update(t, arrived, u)
        slots.append((est._memo._slot, len(est._memo.nodes)))
        if k % 10 == 9 and k < 400:  # run from the first period: every 10th is enough
            z_ref, P_ref = ref.run(np.zeros(NX), list(zip(applied, measured, strict=True)))
            worst_z = max(worst_z, np.abs(z - z_ref).max() / np.abs(z_ref).max())
            worst_P = max(worst_P, np.abs(est.P - P_ref).max() / np.abs(P_ref).max())
        u = est.u_op + 2.0 * np.sin(0.7 * k * dt + np.arange(3))  # the next period's force
    return est, worst_z, worst_P, slots


@pytest.mark.parametrize(
    ("dropout", "push_at", "pushed"),
    [(0.0, None, ""), (0.3, None, ""), (0.0, 150, "sway_rate"), (0.0, 150, "velocity")],
    ids=["camera", "dropouts", "push", "end-effector push"],
)
def test_late_samples_give_the_textbook_filters_estimate_and_covariance(dropout, push_at, pushed):
    est, worst_z, worst_P, _ = _camera_run(400, dropout, push_at, pushed=pushed or "sway_rate")
    # The memo reuses a covariance within 1e-8 of the one it stands for.
    assert worst_P < 1e-6, worst_P
    assert worst_z < 1e-5, worst_z
    if push_at is not None:
        assert est.jumps >= 1
        assert (est.sway_jumps >= 1) == (pushed == "sway_rate")


def test_the_camera_pattern_is_memoised():
    """Once the covariance is on its cycle no period is computed in full: none joins
    the recent posteriors a new one is matched with, and no node is added."""
    _, _, _, slots = _camera_run(1300, 0.0, None)  # on its cycle by about 1020
    assert len(set(slots[-200:])) == 1, slots[-200:]
