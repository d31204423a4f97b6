"""The hoisting crane with real sensors and untold delays: ``python -m bench.hoist_sensing``.

Ours only, as shipped: config/crane_hoist.yaml's controller (drives in speed mode) with a
sensor preset (``sensors.preset``: the crane camera, the sway at 25 Hz, 40 ms late, 0.1°
of noise, no sway rate; or perfect), the simulated crane's drives as configured
(``sim.actuator``) with 0, 1 or 2 control periods of actuator delay nobody told the
controller (``sim.actuator.delay_s``), and the load's mass 0.7, 1.0, 1.3 × the model's,
on bench/hoist_peers.py's three hoist-and-travel scenarios (the rope 2.5×). The loop is
the plain library loop (``ctl.step(sim.t, sim.measure())``); the scenario's runner,
metrics and bar are bench/hoist_peers.py's, on the truth: settled within 1 cm and 0.1°
within 1.2× the load's plain Ruckig duration, residual ≤ 0.1°. Prints a markdown table
(about 25 s for both presets' 54 runs here); ``--write`` puts it into bench/results.md, as
``make bench`` does.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from antisway.config import load_config
from bench.hoist_peers import (
    MASS_FACTORS,
    SCENARIOS,
    Scenario,
    measure,
    plain_duration,
    run,
    simulated,
    start_state,
)
from bench.quality import MAX_RATIO, MAX_RESIDUAL_DEG, ROOT, write_section
from controller import AntiSwayController
from model.hoist import HoistParams
from sim import Simulator

PRESETS = ("crane_camera", "perfect")
HEADER = (
    "| sensors | untold delay | missed | worst ratio | worst residual ° | the cases that miss |",
    "|---|---:|---:|---:|---:|---|",
)
UNTOLD_DELAYS = (0, 1, 2)


class _MeasuredLaw:
    """Our controller stepped on what the simulator's sensors deliver (the runner's true
    state is only the plant's), for bench/hoist_peers.py's runner: ``set_target``,
    ``step(t, x)`` and ``reference``."""

    def __init__(self, ctl: AntiSwayController, sim: Simulator):
        self._ctl, self._sim = ctl, sim
        self.reference = ctl.reference

    def set_target(self, position, limits=None, t=None):
        return self._ctl.set_target(position, limits, t)

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        return self._ctl.step(t, self._sim.measure())


def run_case(scenario: Scenario, mass_factor: float, preset: str, delay: int):
    """One closed loop; returns (its HoistMetrics, the plain duration s)."""
    overrides = [f"sensors.preset={preset}", "controller.solver.time_limit_fraction=null"]
    cfg = load_config(ROOT / "config" / "crane_hoist.yaml", overrides)
    model: HoistParams = cfg.plant
    truth = replace(model, m_s=mass_factor * model.m_s)
    dt = cfg.controller.dt
    start = tuple(start_state(scenario))
    drives = replace(cfg.sim.actuator, delay_s=delay * dt)
    sim = Simulator(
        truth, replace(cfg.sim, initial_state=start, actuator=drives), dt, cfg.sim_sensors
    )
    law = _MeasuredLaw(AntiSwayController(model, cfg.controller, cfg.sensors), sim)
    trace = run(law, scenario, truth, dt, simulated(sim))
    plain = plain_duration(model, scenario)
    return measure(trace, scenario.targets[-1], plain, model.g), plain


def rows(presets=PRESETS):
    """Markdown rows, the header first: per preset and untold delay, the misses over the
    scenarios and masses, the worst settle ratio and residual, and the cases that miss."""
    yield from HEADER
    for preset in presets:
        for delay in UNTOLD_DELAYS:
            cases = [
                (scenario.name, factor, run_case(scenario, factor, preset, delay)[0])
                for scenario in SCENARIOS
                for factor in MASS_FACTORS
            ]
            missed = [
                (name, factor, m)
                for name, factor, m in cases
                if m.fault or m.settle_ratio > MAX_RATIO or not m.residual_deg <= MAX_RESIDUAL_DEG
            ]
            ratio = max(m.settle_ratio for _, _, m in cases)
            residual = max(m.residual_deg for _, _, m in cases)
            which = "; ".join(
                f"{name}, m ×{factor}: "
                + ("not settled" if math.isinf(m.settle_ratio) else f"{m.settle_ratio:.2f}×")
                + f", {m.residual_deg:.3f}°"
                for name, factor, m in missed
            )
            worst = "not settled" if math.isinf(ratio) else f"{ratio:.2f}"
            yield (
                f"| {preset} | {delay} | {len(missed)}/{len(cases)} | {worst} | "
                f"{residual:.3f} | {which or '–'} |"
            )


def section() -> list[str]:
    """Its section of bench/results.md (``make bench``), between its markers."""
    started = time.monotonic()
    table = list(rows())
    return [
        "<!-- hoist_sensing:start -->",
        "## The hoisting crane with real sensors and untold delays (bench/hoist_sensing.py)",
        "",
        f"- config/crane_hoist.yaml as shipped (speed-mode drives), the three hoist moves x "
        f"the load's mass ±30 %, each preset and untold delay in control periods; "
        f"{len(table) - 2} rows in {time.monotonic() - started:.0f} s; the bar: settled "
        "(1 cm, 0.1°) within 1.2x the load's plain Ruckig duration, residual ≤ 0.1°",
        "",
        *table,
        "<!-- hoist_sensing:end -->",
    ]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--preset", action="append", choices=PRESETS, help="default: both")
    parser.add_argument(
        "--write", action="store_true", help="write its section of bench/results.md (both presets)"
    )
    args = parser.parse_args(argv)
    if args.write:
        lines = section()
        write_section(lines, marker="hoist_sensing")
        print("\n".join(lines))
        return
    for row in rows(args.preset or PRESETS):
        print(row, flush=True)


if __name__ == "__main__":
    main()
