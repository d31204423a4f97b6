"""The benchmark's shapers, shaped reference and servo PD (bench/shaping.py), and the
quality benchmark's plumbing (bench/quality.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antisway.closed_loop import run_loop
from bench import quality
from bench.shaping import (
    EI_V,
    ServoPD,
    ShapedReference,
    ei,
    plain_reference,
    plain_settings,
    reference_duration,
    servo_sway_frequency,
    zv,
    zvd,
)
from controller import AntiSwayController
from tests.helpers import config

OMEGA = math.sqrt(9.81 / 1.0)  # the crane's design frequency, rad/s
SHAPERS = {"ZV": zv, "ZVD": zvd, "EI": ei}


@pytest.mark.parametrize("name", SHAPERS)
def test_impulses_sum_to_one_and_start_at_zero(name):
    s = SHAPERS[name](OMEGA)
    assert sum(s.amplitudes) == pytest.approx(1.0, abs=1e-15)
    assert s.times[0] == 0.0 and all(a > 0 for a in s.amplitudes)
    assert s.duration == pytest.approx(math.pi / OMEGA * (len(s.times) - 1))


def test_vibration_at_the_design_frequency():
    assert zv(OMEGA).vibration(OMEGA) < 1e-12
    assert zvd(OMEGA).vibration(OMEGA) < 1e-12
    assert ei(OMEGA).vibration(OMEGA) == pytest.approx(EI_V)  # EI allows V there, by design


def test_zvd_and_ei_are_flatter_around_the_design_frequency():
    off = OMEGA * np.array([0.85, 1.15])
    v_zv, v_zvd, v_ei = (SHAPERS[n](OMEGA).vibration(off) for n in ("ZV", "ZVD", "EI"))
    assert np.all(v_zvd < v_zv) and np.all(v_ei < v_zv)
    # EI is zero on either side of ω and stays under V over the widest band.
    grid = OMEGA * np.linspace(0.5, 1.5, 2001)
    v = {n: f(OMEGA).vibration(grid) for n, f in SHAPERS.items()}
    below = {n: np.ptp(grid[vn <= EI_V]) for n, vn in v.items()}
    assert below["EI"] > below["ZVD"] > below["ZV"]
    lower, upper = v["EI"][grid < OMEGA], v["EI"][grid > OMEGA]
    assert lower.min() < 1e-3 and upper.min() < 1e-3


def _residual_amplitude(reference, omega, dt=1e-3) -> float:
    """Residual amplitude of a linear undamped pendulum x'' + ω² x = a(t), at rest before
    the move, once the reference's acceleration a(t) has ended: |∫ a e^{jωτ} dτ| / ω."""
    tau = np.arange(0.0, reference.end_time() + dt, dt)
    a = np.array([reference.at(t)[2][0] for t in tau])
    return abs(np.trapezoid(a * np.exp(1j * omega * tau), tau)) / omega


def test_shaped_ruckig_moves_leave_a_linear_pendulum_at_rest_at_the_design_frequency():
    cfg = config("hanging.yaml")
    omega = servo_sway_frequency(cfg.plant)
    amplitude = {}
    for name, shaper in {"plain": None, **{n: f(omega) for n, f in SHAPERS.items()}}.items():
        reference = ShapedReference(plain_reference(cfg), shaper)
        reference.set_target(0.0, (0.8, 0.0, 0.0))
        amplitude[name] = _residual_amplitude(reference, omega)
        p, v, a = reference.at(reference.end_time())
        np.testing.assert_allclose(p, (0.8, 0.0, 0.0), atol=1e-9)
        np.testing.assert_allclose(np.r_[v, a], 0.0, atol=1e-9)
    assert amplitude["plain"] > 0.01  # m: the plain move leaves it swinging
    assert amplitude["ZV"] < 1e-3 * amplitude["plain"]
    assert amplitude["ZVD"] < 1e-3 * amplitude["plain"]
    assert amplitude["EI"] == pytest.approx(EI_V * amplitude["plain"], rel=0.02)


def test_a_shaped_reference_starts_a_move_only_at_rest():
    cfg = config("hanging.yaml")
    reference = ShapedReference(plain_reference(cfg), zvd(OMEGA))
    duration = reference.set_target(0.0, (0.3, 0.0, 0.0))
    assert duration == pytest.approx(reference_duration(cfg, (0.3, 0.0, 0.0)) + 2 * math.pi / OMEGA)
    with pytest.raises(ValueError, match="only at rest"):
        reference.set_target(1.0, (0.5, 0.0, 0.0))
    reference.set_target(reference.end_time(), (0.5, 0.0, 0.0))


@pytest.mark.parametrize("name", ["hanging.yaml", "default.yaml"])
def test_the_plain_reference_is_the_controllers_with_the_payload_plan_off(name):
    cfg = config(name)
    ctl = AntiSwayController(cfg.plant, plain_settings(cfg.controller), cfg.sensors)
    target = (0.4, 0.3, 0.2)
    ctl.set_target(target)
    ctl.step(0.0, np.zeros(10))
    assert reference_duration(cfg, target) == pytest.approx(ctl.reference.duration(), abs=1e-12)
    # the payload plan shapes the same move: never faster than Ruckig's own
    shaped = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    shaped.set_target(target)
    shaped.step(0.0, np.zeros(10))
    assert shaped.reference.duration() > reference_duration(cfg, target)


def test_servo_pd_with_zvd_moves_the_crane_with_almost_no_residual_sway():
    cfg = config("hanging.yaml")
    pd = ServoPD(cfg, zvd(servo_sway_frequency(cfg.plant)))
    trace = run_loop(cfg, (0.8, 0.0, 0.0), 8.0, controller=pd)
    after = trace.t >= trace.reference_end + 0.5
    assert trace.sway_deg[after].max() < 0.01
    assert np.linalg.norm(trace.final[:3] - (0.8, 0.0, 0.0)) < 1e-3  # a stiff servo
    plain = run_loop(cfg, (0.8, 0.0, 0.0), 8.0, controller=ServoPD(cfg))
    assert plain.sway_deg[plain.t >= plain.reference_end + 0.5].max() > 1.0


def test_an_unknown_variant_runs_as_shipped_and_says_so():
    setup = quality.SETUPS[0]
    ours = quality.CONTROLLERS[0]
    cfg, note = quality.variant_config(setup, [], ours)
    assert note == ""
    unknown = quality.Controller("x", ours.make, ("controller.no_such_key=1",))
    cfg2, note = quality.variant_config(setup, [], unknown)
    assert cfg2 == cfg and "unknown" in note
    bad = quality.Controller("x", ours.make, ("controller.horizon=0",))
    with pytest.raises(quality.ConfigError):
        quality.variant_config(setup, [], bad)


def test_a_case_and_the_results_section(tmp_path):
    setup = quality.SETUPS[0]
    pd_zvd = next(c for c in quality.CONTROLLERS if c.name == "PD + ZVD")
    case = quality.run_case(setup, setup.moves[1], quality.PLANTS[0], pd_zvd)
    assert case.reference_s == pytest.approx(
        reference_duration(config("hanging.yaml"), (0.8, 0, 0))
    )
    assert case.residual_deg < 0.01 and case.fault is None
    assert case.misses == (["ratio"] if case.ratio > quality.MAX_RATIO else [])
    results = tmp_path / "results.md"
    results.write_text("# Benchmark results\n\nspeed table\n")
    lines = quality.section([case], 1.0, quick=True)
    quality.write_section(lines, results)
    quality.write_section(lines, results)  # replaced, not appended twice
    text = results.read_text()
    assert text.startswith("# Benchmark results\n\nspeed table\n")
    assert text.count("<!-- quality:start -->") == 1 and "PD + ZVD" in text


def _a_settled_row(label: str):
    """A real crane case (PD + ZVD's) relabelled as ours with the sensing ``label``,
    settled at its reference's end: the table tests' row to vary."""
    from dataclasses import replace

    setup = quality.SETUPS[0]
    pd_zvd = next(c for c in quality.CONTROLLERS if c.name == "PD + ZVD")
    case = quality.run_case(setup, setup.moves[1], quality.PLANTS[0], pd_zvd)
    return replace(case, controller="ours", sensing=label, settle_s=case.reference_s)


def test_the_shipped_sensors_table_counts_and_lists_the_misses():
    from dataclasses import replace

    label = "crane_camera, delay 2"
    good = _a_settled_row(label)
    bad = replace(good, plant="l ×1.3", residual_deg=0.25)
    rows = quality.shipped_sensing_rows([good, bad])
    assert len(rows) == 3
    cells = [c.strip() for c in rows[2].split("|")]
    assert cells[1:4] == ["crane", label, "1/2"]
    assert cells[5] == "0.250" and "l ×1.3: 1.00×, 0.250" in cells[7]


def test_a_timed_law_times_each_step_and_the_nmpc_table_compares_them(tmp_path):
    from dataclasses import replace

    setup = quality.SETUPS[0]
    ours = quality.CONTROLLERS[0]
    case, times = quality.run_timed(setup, setup.moves[0], quality.PLANTS[0], ours)
    steps = round(setup.duration / config("hanging.yaml").controller.dt)
    assert abs(len(times) - (steps - 1)) <= 1 and np.all(times > 0)  # the first left out
    slow = replace(case, controller=quality.NMPC.name, residual_deg=0.2)
    rows = quality.nmpc_rows([(case, times), (slow, times * 100)])
    cells = [[c.strip() for c in row.split("|")] for row in rows[2:]]
    assert cells[0][2] == ours.name and cells[0][6] == "" and cells[0][7] == "—"
    assert cells[1][6] == "1/100, 1/100" and cells[1][7] == "residual"
    results = tmp_path / "results.md"
    quality.write_section(["<!-- quality:start -->", "q", "<!-- quality:end -->"], results)
    section = quality.nmpc_section([(case, times)], 1.0)
    quality.write_section(section, results, marker="nmpc")
    quality.write_section(section, results, marker="nmpc")  # replaced, not appended twice
    text = results.read_text()
    assert text.count("<!-- nmpc:start -->") == 1 and text.count("<!-- quality:start -->") == 1


def test_over_several_noise_draws_the_table_counts_each_draw_and_gives_the_ranges():
    from dataclasses import replace

    label = "crane_camera, delay 0"
    good = _a_settled_row(label)
    draws = [
        replace(good, plant="l ×1.3", seed=seed, settle_s=good.reference_s * ratio, residual_deg=r)
        for seed, ratio, r in ((0, 1.0, 0.05), (1, 1.5, 0.05), (2, 1.3, 0.2))
    ]
    rows = quality.shipped_sensing_rows([good, *draws])
    cells = [c.strip() for c in rows[2].split("|")]
    assert cells[3] == "2/4"
    assert "l ×1.3: 2/3 (1.30–1.50×, 0.050–0.200)" in cells[7]
    assert "nominal" not in cells[7]
