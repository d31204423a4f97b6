"""The length estimate never makes things worse (issue 18): under every sensor preset,
both configurations and the pole ±30 %, the move with the adaptation on settles no later
and leaves no more residual sway than with it off (bench/quality.py's measures)."""

from __future__ import annotations

import pytest

from bench.quality import PLANTS, SETUPS, Controller, _ours, run_case

PRESETS = ("perfect", "pivot_encoder", "crane_camera")
LENGTHS = [p for p in PLANTS if p[0] in ("l ×0.7", "l ×1.3")]


@pytest.mark.slow
@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("setup", SETUPS, ids=[s.name for s in SETUPS])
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
