"""The README's quality promises at their stated bounds, on a few cases of the bench's
grid (bench/quality.py runs all of them): with perfect sensors the load arrives still
within 1.2× the plain Ruckig move's duration with under 0.1° of sway left at the pole
length and the sphere's mass ±30 %, and on the crane with less residual sway than the
best input shaper at a wrong length; with the shipped sensors and up to two untold
periods of delay the crane meets the 1.2× and 0.1° at the length ±30 % too, and the
inverted pole with its pivot encoder without delay."""

from __future__ import annotations

import pytest

from bench.quality import (
    CONTROLLERS,
    MAX_RATIO,
    MAX_RESIDUAL_DEG,
    PLANTS,
    SETUPS,
    Controller,
    _ours,
    run_case,
)

OURS = Controller("ours", _ours)
SHAPED = [c for c in CONTROLLERS if c.name in ("PD + ZV", "PD + ZVD", "PD + EI")]
MISMATCHES = [p for p in PLANTS if p[0] in ("l ×0.7", "l ×1.3", "m_s ×0.7", "m_s ×1.3")]
CRANE, INVERTED = SETUPS


#: The longer single-axis move of each, and the crane's 3D move (lift and travel: its
#: length fit reads the sphere's vertical acceleration).
MOVES = [(CRANE, 1), (CRANE, 2), (INVERTED, 1)]


@pytest.mark.slow
@pytest.mark.parametrize("plant", MISMATCHES, ids=[p[0] for p in MISMATCHES])
@pytest.mark.parametrize(
    ("setup", "move"), MOVES, ids=[f"{s.name}-{s.moves[m][0]}" for s, m in MOVES]
)
def test_with_a_perfect_sensor_the_load_arrives_still_within_the_bar(setup, move, plant):
    case = run_case(setup, setup.moves[move], plant, OURS)
    assert case.fault is None, case
    assert case.ratio <= MAX_RATIO, case
    assert case.residual_deg <= MAX_RESIDUAL_DEG, case


@pytest.mark.slow
@pytest.mark.parametrize("plant", MISMATCHES[:2], ids=[p[0] for p in MISMATCHES[:2]])
def test_on_the_crane_ours_leaves_less_sway_than_the_best_shaper(plant):
    ours = run_case(CRANE, CRANE.moves[1], plant, OURS)
    best = min(run_case(CRANE, CRANE.moves[1], plant, c).residual_deg for c in SHAPED)
    assert ours.residual_deg <= best, (ours, best)


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0, 2])
@pytest.mark.parametrize("preset", ["pivot_encoder", "crane_camera"])
@pytest.mark.parametrize("plant", [PLANTS[0], *MISMATCHES[:2]], ids=["nominal", "l ×0.7", "l ×1.3"])
def test_on_the_crane_a_real_sensor_and_an_untold_delay_meet_the_bar(preset, delay, plant):
    """The sensing table's crane cases: the shipped presets, the model's length and a
    pole 30 % off it, up to two control periods of actuator delay nobody configured
    (the mass ±30 % and one period in the bench)."""
    case = run_case(CRANE, CRANE.moves[1], plant, OURS, sensing=(preset, delay))
    assert case.fault is None, case
    assert case.ratio <= MAX_RATIO, case
    assert case.residual_deg <= MAX_RESIDUAL_DEG, case


@pytest.mark.slow
@pytest.mark.parametrize(
    "plant", [PLANTS[0], *MISMATCHES], ids=["nominal", *[p[0] for p in MISMATCHES]]
)
def test_the_inverted_pole_with_its_pivot_encoder_meets_the_bar_without_delay(plant):
    """The sensing table's inverted row without delay: the shipped pivot encoder (0.05°
    steps, no sway rate), the length or the mass ±30 %. With one or two untold periods
    a pole 30 % off misses (the README's known limits), so those rows are the bench's."""
    case = run_case(INVERTED, INVERTED.moves[1], plant, OURS, sensing=("pivot_encoder", 0))
    assert case.fault is None, case
    assert case.ratio <= MAX_RATIO, case
    assert case.residual_deg <= MAX_RESIDUAL_DEG, case
