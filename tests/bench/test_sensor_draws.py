"""bench/sensor_draws.py: its draws are seeded and inside the distribution its docstring
gives, a draw's config is the one the controller and the sim both run, and a closed loop
of one draw is judged and tabled."""

from __future__ import annotations

import pytest

from bench import sensor_draws as draws
from bench.quality import SETUPS, load


@pytest.mark.parametrize("setup_index", range(len(SETUPS)))
def test_the_draws_are_seeded_and_inside_their_distribution(setup_index):
    nominal = load(SETUPS[setup_index])
    seen = set()
    for k in range(30):
        overrides, sensor, plant, target = draws.draw(setup_index, k)
        assert draws.draw(setup_index, k) == (overrides, sensor, plant, target)
        cfg = load(SETUPS[setup_index], overrides[len(draws.DETERMINISTIC) :])
        assert cfg.sim_sensors == cfg.sensors  # the controller told the rig's datasheet
        assert 0.7 <= cfg.truth.l / nominal.plant.l <= 1.3
        assert 0.7 <= cfg.truth.m_s / nominal.plant.m_s <= 1.3
        assert cfg.plant == nominal.plant  # the model stays the shipped one
        assert all(abs(v) <= b for v, b in zip(target, draws.TARGET_BOX, strict=True))
        assert round(cfg.sim.actuator.delay_s / cfg.controller.dt) in draws.UNTOLD_DELAYS
        measured = cfg.sensors.measured()
        assert "sway" in measured and "sway_rate" not in measured
        seen.add(sensor)
    assert len(seen) > 20  # the draws differ
    assert draws.draw(setup_index, 0, seed=2) != draws.draw(setup_index, 0)


def test_a_draw_is_judged_and_tabled():
    case = draws.run_draw((0, 0, draws.SEED))
    assert case.setup == "crane" and case.controller == "ours" and case.seed == 0
    assert case.reference_s > 0 and case.peak_sway_deg > 0
    lines = draws.section([case], 1.0)
    assert lines[0] == "<!-- sensor_draws:start -->" and lines[-1] == "<!-- sensor_draws:end -->"
    summary = next(line for line in lines if line.startswith("| crane |"))
    assert summary.split("|")[2].strip() == f"{int(bool(case.misses))}/1"
    assert any(case.sensing in line for line in lines)
