"""The length estimate never makes things worse (issue 18): under every sensor preset,
both configurations and the pole ±30 %, the move with the adaptation on settles no later
and leaves no more residual sway than with it off (bench/quality.py's measures).

One pairing is left out: the inverted pole with the crane camera (25 Hz, 40 ms late)
does not settle even at the model's own length, adapted or not, so there is no outcome
for the adaptation to keep; the second test holds that, and fails the day it settles
(then the pairing belongs in the first).
"""

from __future__ import annotations

import pytest

from bench.quality import PLANTS, SETUPS, Controller, _ours, run_case

PRESETS = ("perfect", "pivot_encoder", "crane_camera")
LENGTHS = [p for p in PLANTS if p[0] in ("l ×0.7", "l ×1.3")]


PAIRS = [
    (setup, preset)
    for setup in SETUPS
    for preset in PRESETS
    if (setup.name, preset) != ("inverted", "crane_camera")
]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("setup", "preset"), PAIRS, ids=[f"{setup.name}-{preset}" for setup, preset in PAIRS]
)
def test_adapted_is_never_worse_than_not_adapted(setup, preset):
    move = setup.moves[1]  # the longer single-axis move
    for plant in LENGTHS:
        cases = {
            adapt: run_case(
                setup,
                move,
                plant,
                Controller(
                    "ours",
                    _ours,
                    (f"sensors.preset={preset}", f"controller.plan.adapt_length={adapt}"),
                ),
            )
            for adapt in ("true", "false")
        }
        on, off = cases["true"], cases["false"]
        why = f"{plant[0]}: adapted {on}, not adapted {off}"
        assert on.fault is None or off.fault is not None, why
        assert on.residual_deg <= off.residual_deg + 0.01, why
        assert on.ratio <= off.ratio + 0.05, why


@pytest.mark.slow
def test_the_inverted_pole_with_the_crane_camera_does_not_settle_at_the_models_length():
    inverted = next(s for s in SETUPS if s.name == "inverted")
    case = run_case(
        inverted, inverted.moves[1], PLANTS[0], Controller("ours", _ours), ("crane_camera", 0)
    )
    assert case.fault is None and case.settle_s is None, case
