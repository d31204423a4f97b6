"""Offset-free tracking: model mismatch, a steady wind, and sensor noise (issue 6)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from antisway.closed_loop import run_loop, tilted_state
from controller import AntiSwayController
from controller.estimator import DisturbanceEstimator
from model import NX, sway_deg
from model.sensors import CHANNELS, Sample
from tests.helpers import config


def perfect_samples(t: float, x) -> list[Sample]:
    """Every channel of the state x (10,), exact, measured at t."""
    return [Sample(name, t, tuple(np.asarray(x)[part])) for name, part in CHANNELS.items()]


TARGET = [0.5, 0.0, 0.0]
#: config, run s, and when the offset is gone, s after the reference's end: the inverted
#: rig learns a steady push on its sphere slowly (config/default.yaml's
#: sphere_force_drift 0.001 N/√s, chosen for its encoder's steps: 2.2 mm left at 4 s,
#: 0.7 mm at 5 s; 0.003 had it within 2 mm at 3 s).
CASES = {"inverted": ("default.yaml", 8.0, 5.0), "hanging": ("hanging.yaml", 8.0, 3.0)}


def _mismatched(name: str, estimator: bool):
    base = config(name)
    m_s_true = 1.3 * base.plant.m_s
    wind = 0.1 * m_s_true * base.plant.g  # 10 % of the true sphere weight, N
    cfg = config(
        name,
        [
            f"sim.plant.m_s={m_s_true}",
            f"sim.plant.m_e={0.8 * base.plant.m_e}",
            f"sim.wind.force=[{wind}, 0, 0]",
            f"controller.estimator.enabled={str(estimator).lower()}",
        ],
    )
    return cfg, wind, m_s_true


@pytest.mark.parametrize("case", CASES)
def test_estimator_removes_the_offset_and_holds_the_true_lean(case):
    name, duration, settled = CASES[case]
    cfg, wind, m_s_true = _mismatched(name, estimator=True)
    trace = run_loop(cfg, TARGET, duration=duration)
    after = trace.t >= trace.reference_end + settled
    assert after.any()
    err = np.linalg.norm(trace.x[after, :3] - TARGET, axis=1)
    assert err.max() < 0.002, err.max()
    # The pole lines up with gravity plus wind: atan(F / (m_s g)) from the vertical,
    # the inverted one leaning into the wind (x_AB < 0), the load hanging off it.
    lean = np.degrees(np.arctan(wind / (m_s_true * cfg.plant.g)))
    signed = np.sign(trace.x[after, 6]) * sway_deg(trace.x[after], cfg.truth.l)  # y_AB is 0
    expected = -lean if case == "inverted" else lean
    assert np.abs(signed - expected).max() < 0.2, (signed.min(), signed.max(), expected)


@pytest.mark.parametrize("case", CASES)
def test_without_the_estimator_the_offset_stays(case):
    name, duration, _ = CASES[case]
    cfg, _, _ = _mismatched(name, estimator=False)
    # long rails: the crane's trolley swings past the end stops on its way to its offset
    cfg = replace(cfg, sim=replace(cfg.sim, travel_margin=100.0))
    trace = run_loop(cfg, TARGET, duration=duration)
    after = trace.t >= trace.reference_end + 3.0
    err = np.linalg.norm(trace.x[after, :3] - TARGET, axis=1)
    # Measured here: about 0.43 m (inverted) and 0.45 m (hanging): the wind and the
    # wrong masses hold the end-effector far from the target.
    assert err.min() > 0.1, err.min()


#: Every channel noisy (sway: degrees of the pole's angle, 0.5 mm at 0.5 m).
NOISE = [
    "preset=perfect",
    "position.std=0.0005",
    "velocity.std=0.005",
    "sway.std=0.06",
    "sway_rate.std=0.6",
]


def test_with_sensor_noise_the_move_still_passes_and_the_filter_told_of_it_smooths_the_force():
    runs = {}
    for told in (True, False):
        # told: the datasheet (sensors) says what the rig's sensors do; untold: the rig's
        # (sim.sensors) are noisy, the datasheet says perfect
        where = "sensors" if told else "sim.sensors"
        overrides = [f"{where}.{o}" for o in NOISE] + ([] if told else ["sensors.preset=perfect"])
        cfg = config("default.yaml", overrides)
        runs[told] = (cfg, run_loop(cfg, TARGET, duration=3.5, x0=tilted_state(cfg, 5.0)))
    cfg, trace = runs[True]
    lim = cfg.controller.limits
    assert trace.sway_deg.max() <= lim.sway_deg
    after = trace.t >= trace.reference_end + 1.5
    assert np.linalg.norm(trace.x[after, :3] - TARGET, axis=1).max() < 0.01
    assert trace.sway_deg[after].max() < 0.5
    std = {k: tr.u[tr.t >= tr.reference_end + 1.5, 0].std() for k, (_, tr) in runs.items()}
    assert std[True] < 0.75 * std[False], std  # measured: 0.21 N against 0.40 N


def test_estimator_sees_a_force_offset_and_a_sphere_force_apart():
    cfg = config("default.yaml", ["sensors.preset=perfect"])
    est = DisturbanceEstimator(cfg.plant, cfg.controller, cfg.sensors)
    d_true = np.array([0.7, -0.4, 1.1, 0.05, -0.02])
    z = np.r_[np.zeros(NX), d_true]
    est.reset(np.zeros(NX))
    u = est.u_op.copy()
    dt = cfg.controller.dt
    for k in range(1, 501):  # 2.5 s: the uncontrolled inverted model grows like exp(4.6 t)
        z = est.A @ z + est.B @ (u - est.u_op)
        est.update(k * dt, perfect_samples(k * dt, z[:NX]), u)
    np.testing.assert_allclose(est.disturbance, d_true, rtol=1e-3, atol=1e-4)


def test_stats_report_the_disturbance():
    cfg, _, _ = _mismatched("default.yaml", estimator=True)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    run_loop(cfg, TARGET, duration=2.0, controller=ctl)
    d = np.array(ctl.stats.disturbance)
    assert d.shape == (5,) and abs(d[3]) > 0.05  # the wind on the sphere, N


def test_a_push_is_a_jump_of_the_state_not_a_disturbance():
    from dataclasses import replace

    from sim import Impulse

    peaks = {}
    for estimator in (True, False):
        cfg = config("default.yaml", [f"controller.estimator.enabled={str(estimator).lower()}"])
        cfg = replace(cfg, sim=replace(cfg.sim, impulses=(Impulse(0.5, (0.05, 0.0, 0.0)),)))
        ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
        trace = run_loop(cfg, [0.0, 0.0, 0.0], duration=3.0, controller=ctl)
        peaks[estimator] = trace.sway_deg.max()
        if estimator:
            assert ctl.estimator.jumps >= 1
            assert ctl.estimator.sway_jumps >= 1  # a push on the pole: the sway shows it
            assert np.abs(ctl.estimator.disturbance).max() < 0.05  # N: nothing booked
    # Booked as a sphere force, the push doubled the peak (8.9° against 4.2°).
    assert peaks[True] < 1.1 * peaks[False], peaks


def test_an_untold_delay_jumps_the_end_effector_but_not_the_sway():
    """Two periods nobody told: the first forces act late, and the velocity's innovation
    reads as a jump; the sway's does not, so the length fit keeps its first window (it
    takes the positions as they come, and a jump of the end-effector does not spoil it)."""
    cfg = config("hanging.yaml", ["sim.actuator.delay_s=0.04"])
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    run_loop(cfg, TARGET, duration=1.0, controller=ctl)
    assert ctl.estimator.jumps >= 1
    assert ctl.estimator.sway_jumps == 0


def test_an_untold_delay_leaves_the_sway_estimate_with_the_truth():
    """The end-effector's jumps of an untold delay open the end-effector's state, not the
    sphere's: between the camera's samples (25 Hz, 40 ms late) the sway estimate stays
    with the true sway (it swung by up to 160 mm while the true sway was under 16 mm when
    every jump opened the whole state)."""
    from sim import Simulator

    cfg = config("hanging.yaml", ["sim.actuator.delay_s=0.04"])
    sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    ctl.set_target((0.3, 0.0, 0.0))
    errors = []
    while sim.t < 1.0:
        ctl.step(sim.t, sim.measure())
        if ctl.delay_steps:  # measured: the estimate is for when the force acts
            break
        errors.append(abs(ctl.estimate[6] - sim.state[6]))
        sim.step(np.array(ctl.stats.u))
    assert ctl.estimator.jumps >= 1 and len(errors) >= 8
    assert max(errors) < 0.005, max(errors)  # m


def test_a_new_delay_gives_the_filter_the_forces_that_acted():
    """Fed the forces of no delay and then told the forces of two periods', the filter is
    where one given those from the start is (its history reaches back to the start)."""
    from controller.command_delay import CommandDelay
    from sim import Simulator

    cfg = config("hanging.yaml", ["sim.actuator.delay_s=0.04", "controller.delay.identify=false"])
    dt = cfg.controller.dt
    sim = Simulator(cfg.truth, cfg.sim, dt, cfg.sim_sensors)
    told, late = (DisturbanceEstimator(cfg.plant, cfg.controller, cfg.sensors) for _ in range(2))
    A, B = told.plant_matrices()
    forces = CommandDelay(cfg.controller, cfg.sensors.measured(), A, B, told.u_op)
    sent = [told.u_op] * 3  # the forces sent, oldest first (u_op before the first)
    for k in range(40):
        t = k * dt
        samples = sim.measure()
        told.update(t, samples, sent[-3])  # sent two periods before the last: acted
        late.update(t, samples, sent[-1])  # the last sent: what no delay would act
        u = told.u_op + np.array([8.0 * np.sin(3.0 * t), 4.0 * np.cos(2.0 * t), 0.0])
        sent.append(u)
        forces.advance(t, dt)  # as the controller's step: it begins, then it sends
        forces.sent.appendleft(u)
        sim.step(u)
    assert np.abs(late.z - told.z).max() > 1e-3  # the forces of no delay mislead it
    forces.advance(40 * dt, dt)  # the next step begins: the delay is found then
    forces.set_steps(2)
    z = late.reinput(lambda t_i: forces.acting(t_i, dt))
    np.testing.assert_allclose(z, told.z, rtol=0, atol=1e-9)
    np.testing.assert_allclose(late.P, told.P, rtol=0, atol=1e-12)
