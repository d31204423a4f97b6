"""Random sway sensors, plants, untold delays and moves: ``python -m bench.sensor_draws``
(also in ``make bench``).

bench/quality.py judges the shipped presets on the bench's own moves; this draws the
cases a user's rig would bring. Each draw, per configuration (the crane, the inverted
pole): a sway sensor (rate every control period, 100, 50 or 25 Hz; latency 0, 10, 20 or
40 ms; noise σ 0, 0.02, 0.05 or 0.1°; quantum none or 0.05°; dropout 0, 10 or 30 %; no
sway rate; the end-effector's encoders exact), the controller told its datasheet (the
same ``sensors`` for the sim and the controller); the pole's length and the sphere's
mass each uniform in ±30 % of the model's; 0, 1 or 2 control periods of actuator delay
nobody told the controller; a target uniform in ±0.6 m, ±0.5 m, ±0.2 m (x, y, z) from
the start at rest. Ours only, judged like bench/quality.py's cases (its metrics, its
bar). The draws are seeded: the same seed gives the same cases. Writes its section of
bench/results.md.
"""

from __future__ import annotations

import argparse
import random
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from bench.quality import (
    CONTROLLERS,
    DETERMINISTIC,
    MAX_RATIO,
    MAX_RESIDUAL_DEG,
    SETUPS,
    Case,
    _num,
    judged_case,
    load,
    write_section,
)

#: Draws per configuration, and the seed of the first.
DRAWS = 20
SEED = 1
RATES_HZ = (0.0, 100.0, 50.0, 25.0)  # 0: every control period
LATENCIES_S = (0.0, 0.01, 0.02, 0.04)
STDS_DEG = (0.0, 0.02, 0.05, 0.1)
QUANTA_DEG = (0.0, 0.0, 0.05)
DROPOUTS = (0.0, 0.0, 0.1, 0.3)
UNTOLD_DELAYS = (0, 1, 2)
PLANT_SPREAD = 0.3
TARGET_BOX = (0.6, 0.5, 0.2)


def draw(setup_index: int, k: int, seed: int = SEED) -> tuple[tuple[str, ...], str, str, tuple]:
    """Draw ``k`` of a configuration: (config overrides, the sensor's label, the plant's
    label, the target (3,) m)."""
    r = random.Random(f"{seed}-{setup_index}-{k}")
    nominal = load(SETUPS[setup_index]).plant
    rate, latency = r.choice(RATES_HZ), r.choice(LATENCIES_S)
    std, quantum, dropout = r.choice(STDS_DEG), r.choice(QUANTA_DEG), r.choice(DROPOUTS)
    delay = r.choice(UNTOLD_DELAYS)
    length = r.uniform(1.0 - PLANT_SPREAD, 1.0 + PLANT_SPREAD)
    mass = r.uniform(1.0 - PLANT_SPREAD, 1.0 + PLANT_SPREAD)
    target = tuple(round(r.uniform(-b, b), 2) for b in TARGET_BOX)
    dt = load(SETUPS[setup_index]).controller.dt
    overrides = (
        *DETERMINISTIC,
        "sensors.preset=perfect",
        f"sensors.sway.rate_hz={rate}",
        f"sensors.sway.latency_s={latency}",
        f"sensors.sway.std={std}",
        f"sensors.sway.quantum={quantum}",
        f"sensors.sway.dropout={dropout}",
        "sensors.sway_rate.measured=false",
        f"sim.plant.l={length * nominal.l}",
        f"sim.plant.m_s={mass * nominal.m_s}",
        f"sim.actuator.delay_s={delay * dt}",
        f"sim.seed={k}",
    )
    sensor = (
        f"{'every period' if rate == 0 else f'{rate:g} Hz'}, {latency * 1000:g} ms, "
        f"σ {std:g}°, q {quantum:g}°, drop {dropout:.0%}, delay {delay}"
    )
    return overrides, sensor, f"l ×{length:.2f}, m_s ×{mass:.2f}", target


def run_draw(job: tuple[int, int, int]) -> Case:
    """One draw's closed loop (setup index, draw index, seed)."""
    setup_index, k, seed = job
    setup = SETUPS[setup_index]
    overrides, sensor, plant, target = draw(setup_index, k, seed)
    cfg = load(setup, overrides[len(DETERMINISTIC) :])
    ours = next(c for c in CONTROLLERS if c.name == "ours")
    return judged_case(setup, (str(target), target), plant, ours, cfg, sensing=sensor, seed=k)


def run_all(draws: int = DRAWS, seed: int = SEED, workers: int = 2) -> list[Case]:
    """Every draw of both configurations, on ``workers`` processes."""
    jobs = [(i, k, seed) for i in range(len(SETUPS)) for k in range(draws)]
    if workers <= 1:
        return [run_draw(job) for job in jobs]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(run_draw, jobs))


def section(cases: list[Case], seconds: float, seed: int = SEED) -> list[str]:
    """The section of bench/results.md, between its markers."""
    lines = [
        "<!-- sensor_draws:start -->",
        "## Random sway sensors, plants, untold delays and moves (bench/sensor_draws.py)",
        "",
        f"- {len(cases)} closed loops in {seconds:.0f} s, seed {seed}; ours only; the "
        "draws as bench/sensor_draws.py's docstring says; miss as in the quality tables "
        f"(ratio > {MAX_RATIO}, residual > {MAX_RESIDUAL_DEG}°, peak sway over the limit, "
        "a fall)",
        "",
        "| configuration | missed | fell | worst ratio | worst residual ° | residual median ° |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for setup in SETUPS:
        group = [c for c in cases if c.setup == setup.name]
        ok = [c for c in group if not c.fault]
        lines.append(
            f"| {setup.name} | {sum(bool(c.misses) for c in group)}/{len(group)} "
            f"| {len(group) - len(ok)} "
            f"| {_num(max((c.ratio for c in ok), default=float('inf')), 2)} "
            f"| {_num(max((c.residual_deg for c in ok), default=float('inf')), 3)} "
            f"| {_num(float(np.median([c.residual_deg for c in ok])) if ok else float('inf'), 3)} |"
        )
    lines += [
        "",
        "| configuration | sway sensor (rate, latency, σ, quantum, dropout), untold delay "
        "| plant | target m | ratio | residual ° | peak sway ° | miss |",
        "|---|---|---|---|---:|---:|---:|---|",
    ]
    for c in cases:
        lines.append(
            f"| {c.setup} | {c.sensing} | {c.plant} | {c.move} | {_num(c.ratio, 2)} "
            f"| {c.residual_deg:.3f} | {c.peak_sway_deg:.1f} "
            f"| {', '.join(c.misses) or '—'} |"
        )
    lines.append("<!-- sensor_draws:end -->")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=DRAWS, help="per configuration")
    parser.add_argument("--seed", type=int, default=SEED)
    args = parser.parse_args(argv)
    started = time.monotonic()
    cases = run_all(args.draws, args.seed)
    lines = section(cases, time.monotonic() - started, args.seed)
    write_section(lines, marker="sensor_draws")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
