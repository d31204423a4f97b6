"""The control-quality benchmark: ``python -m bench.quality [--quick]`` (also in ``make bench``).

Every case is one closed loop (antisway.closed_loop) of a control law and the nonlinear
simulator, from rest at the origin, with the controller's model nominal and the
simulated plant varied (sim.plant: pole length ×0.7 … ×1.3, sphere mass ×0.7 and ×1.3);
both shipped configurations, deterministic (``controller.solver.time_limit_fraction:
null``). Per case (antisway.metrics):

* settle time / reference duration: settled = within 1 cm of the target and under 0.1°
  of sway from then on, counted from the move's start, and for at least one sway period
  2π√(l/g) of the simulated pole before the run ends; the reference duration is the
  plain Ruckig move's with the configured limits and the controller's acceleration cap
  (bench.shaping.reference_duration), the same denominator for every controller;
* residual sway: the peak sway from 0.5 s after the law's own reference ends to the end
  of the run (at least a sway period later);
* peak sway, and the peak horizontal force |u_x|, |u_y|.

A case misses when the ratio exceeds 1.2, the residual 0.1°, the peak sway the sway
limit, or the plant falls. These cases run with perfect sensors (``sensors.preset:
perfect``); the sensing axis runs the shipped sensor presets (the pivot encoder, the
crane camera) × the plant variations × 0, 1 and 2 control periods of actuator delay
that nobody told the controller (``sim.actuator.delay_s``), ours beside the shaped PDs
(which read only the end-effector's encoders). Metrics judge the true state, never
the measured one. A last table runs ours alone with each configuration's own preset
(the crane's camera, the inverted pole's encoder) on every move, the same plants and
delays, over :data:`NOISE_SEEDS` draws of the sensors' noise (``sim.seed``: the other
tables draw one, seed 0, and a single draw of the inverted pole's misses was 6 of 45
where the next four drew 10-12). Writes its section of bench/results.md and
bench/residual_vs_length.png.
"""

from __future__ import annotations

import argparse
import math
import re
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from antisway.closed_loop import new_controller, run_loop
from antisway.config import Config, ConfigError, load_config
from antisway.metrics import peak_force, residual_sway, settle_time
from bench.nmpc import NMPCPeer
from bench.shaping import (
    SERVO_DAMPING,
    SERVO_RATIO,
    ServoPD,
    TargetLaw,
    ei,
    plain_reference,
    plain_settings,
    reference_duration,
    servo_sway_frequency,
    zv,
    zvd,
)
from controller import AntiSwayController
from controller.qp import lqr_terms
from model import POS

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).with_name("results.md")
PLOT = Path(__file__).with_name("residual_vs_length.png")
DETERMINISTIC = ("controller.solver.time_limit_fraction=null",)
PERFECT = ("sensors.preset=perfect",)
#: The sensing axis: presets, untold delays (control periods), plants.
SENSOR_PRESETS = ("pivot_encoder", "crane_camera")
UNTOLD_DELAYS = (0, 1, 2)
SENSING_PLANTS = ("nominal", "l ×0.7", "l ×1.3", "m_s ×0.7", "m_s ×1.3")
#: The noise draws (``sim.seed``) of the last table, each configuration's own sensors.
NOISE_SEEDS = (0, 1, 2, 3, 4)
MAX_RATIO = 1.2
MAX_RESIDUAL_DEG = 0.1
RESIDUAL_AFTER_S = 0.5


@dataclass(frozen=True)
class Setup:
    """A shipped configuration and its benchmark moves: (name, target (3,) m), run for
    ``duration`` s (long enough to settle and to see a sway period after the residual
    window opens, for the slowest shaper)."""

    name: str
    path: str
    moves: tuple[tuple[str, tuple[float, float, float]], ...]
    duration: float


SETUPS = (
    Setup(
        "crane",
        "config/hanging.yaml",
        (("x 0.3 m", (0.3, 0.0, 0.0)), ("x 0.8 m", (0.8, 0.0, 0.0)), ("3D", (0.4, 0.3, 0.2))),
        9.0,
    ),
    Setup(
        "inverted",
        "config/default.yaml",
        (("x 0.3 m", (0.3, 0.0, 0.0)), ("x 0.5 m", (0.5, 0.0, 0.0)), ("3D", (0.4, 0.3, 0.2))),
        5.0,
    ),
)
#: The simulated plant's variations: (name, PlantParams field, factor on the model's value).
PLANTS = (
    ("nominal", "l", 1.0),
    ("l ×0.7", "l", 0.7),
    ("l ×0.85", "l", 0.85),
    ("l ×1.15", "l", 1.15),
    ("l ×1.3", "l", 1.3),
    ("m_s ×0.7", "m_s", 0.7),
    ("m_s ×1.3", "m_s", 1.3),
)
#: Our controller's variants: name → config overrides. "before" switches the new parts
#: (issue 11's payload planning and length adaptation) off, for the before/after.
VARIANTS = {
    "ours": (),
    "ours, new parts off": ("controller.plan.payload=false", "controller.plan.adapt_length=false"),
}


class LQRTracker(TargetLaw):
    """The LQR law of our weights (``controller.qp.lqr_terms``' DARE gain K of the
    augmented model ξ = [x; u_prev − u_op]) tracking the plain reference with our
    feed-forward: position and velocity from the reference, sway sign·l·a/g and its rate
    sign·l·j/g, force (m_e+m_s)·a; u = u_op + u_ref − K (ξ − ξ_ref), clipped to the limits."""

    def __init__(self, cfg: Config):
        super().__init__(plain_reference(cfg))
        plant = cfg.plant
        self._K = lqr_terms(plant, plain_settings(cfg.controller))[3]  # end-effector weights
        self._dt = cfg.controller.dt
        self._mass = plant.total_mass
        self._sway_gain = plant.sign * plant.l / plant.g
        self._u_op = np.array([0.0, 0.0, plant.total_mass * plant.g])
        self._u_prev, self._u_ref_prev = self._u_op.copy(), np.zeros(3)
        self._force_min = np.asarray(cfg.controller.limits.force_min)
        self._force_max = np.asarray(cfg.controller.limits.force_max)

    def step(self, t: float, y) -> np.ndarray:
        """The force (3,) N at t s for the samples y (the newest of each channel)."""
        self._start(t)
        x = self._seen(y)
        s = self.reference.sample(t, self._dt, 0)
        a = s.acceleration[0]
        x_ref = np.r_[
            s.position[0], s.velocity[0], self._sway_gain * a[:2], self._sway_gain * s.jerk[0, :2]
        ]
        u_ref = self._mass * a
        xi = np.r_[np.asarray(x) - x_ref, self._u_prev - self._u_op - self._u_ref_prev]
        u = np.clip(self._u_op + u_ref - self._K @ xi, self._force_min, self._force_max)
        self._u_prev, self._u_ref_prev = u, u_ref
        return u


@dataclass(frozen=True)
class Controller:
    """A benchmarked law: ``make(cfg)`` builds it on the model's config; ``overrides``
    are config overrides of our variants (ours re-tunes itself in its step)."""

    name: str
    make: Callable[[Config], object]
    overrides: tuple[str, ...] = ()


def _ours(cfg: Config) -> AntiSwayController:
    return new_controller(cfg)


def _pd(shaper):
    def make(cfg: Config) -> ServoPD:
        return ServoPD(cfg, None if shaper is None else shaper(servo_sway_frequency(cfg.plant)))

    return make


CONTROLLERS = (
    *(Controller(name, _ours, overrides) for name, overrides in VARIANTS.items()),
    Controller("PD + ZV", _pd(zv)),
    Controller("PD + ZVD", _pd(zvd)),
    Controller("PD + EI", _pd(ei)),
    Controller("PD unshaped", _pd(None)),
    Controller("LQR", LQRTracker),
)


@dataclass
class Case:
    """One closed loop's outcome (see the module docstring)."""

    setup: str
    move: str
    plant: str
    controller: str
    reference_s: float
    settle_s: float | None
    residual_deg: float
    peak_sway_deg: float
    peak_force_n: float
    fault: str | None
    sway_limit_deg: float
    note: str = ""
    sensing: str = "perfect"
    seed: int = 0

    @property
    def ratio(self) -> float:
        return math.inf if self.settle_s is None else self.settle_s / self.reference_s

    @property
    def misses(self) -> list[str]:
        if self.fault:
            return [self.fault]
        out = []
        if self.ratio > MAX_RATIO:
            out.append("ratio" if self.settle_s is not None else "not settled")
        if not self.residual_deg <= MAX_RESIDUAL_DEG:
            out.append("residual")
        if self.peak_sway_deg > self.sway_limit_deg:
            out.append("sway limit")
        return out


def load(setup: Setup, overrides=()) -> Config:
    return load_config(ROOT / setup.path, [*DETERMINISTIC, *overrides])


def variant_config(setup: Setup, plant_overrides, controller: Controller) -> tuple[Config, str]:
    """The config a controller runs on, and a note when its variant's overrides are
    unknown to the config loader (then it runs as shipped)."""
    if not controller.overrides:
        return load(setup, plant_overrides), ""
    try:
        return load(setup, [*plant_overrides, *controller.overrides]), ""
    except ConfigError as e:
        if not any("unknown key" in m for m in e.errors):
            raise
        return load(setup, plant_overrides), "overrides unknown: ran as shipped"


def run_case(
    setup: Setup,
    move,
    plant,
    controller: Controller,
    sensing: tuple[str, int] | None = None,
    seed: int = 0,
) -> Case:
    """One closed loop; ``sensing``: (sensor preset, untold delay in control periods),
    None = perfect sensors and no delay; ``seed``: the simulator's (``sim.seed``: its
    sensors' noise, dropouts and disturbances)."""
    plant_name, field, factor = plant
    nominal = load(setup)
    plant_overrides = (
        [] if factor == 1.0 else [f"sim.plant.{field}={factor * getattr(nominal.plant, field)}"]
    )
    if sensing is None:
        plant_overrides += PERFECT
    else:
        preset, delay = sensing
        plant_overrides += [
            f"sensors.preset={preset}",
            f"sim.actuator.delay_s={delay * nominal.controller.dt}",
        ]
    if seed:
        plant_overrides.append(f"sim.seed={seed}")
    cfg, note = variant_config(setup, plant_overrides, controller)
    label = "perfect" if sensing is None else f"{sensing[0]}, delay {sensing[1]}"
    return judged_case(setup, move, plant_name, controller, cfg, note, label, seed)


def judged_case(
    setup: Setup,
    move,
    plant_name: str,
    controller: Controller,
    cfg: Config,
    note: str = "",
    sensing: str = "perfect",
    seed: int = 0,
) -> Case:
    """One closed loop of ``controller`` on ``cfg`` (the setup's config with the case's
    overrides) to the ``move`` (name, target (3,) m), judged on the true state against
    the setup's own reference duration (the module docstring's metrics)."""
    move_name, target = move
    trace = run_loop(
        cfg,
        target,
        setup.duration,
        controller=controller.make(cfg),
        allow_fault=True,
    )
    sway = trace.sway_deg
    period = 2 * math.pi * math.sqrt(cfg.truth.l / cfg.truth.g)  # the simulated sway's
    return Case(
        setup=setup.name,
        move=move_name,
        plant=plant_name,
        controller=controller.name,
        reference_s=reference_duration(load(setup), target),
        settle_s=settle_time(trace.t, trace.x[:, POS], sway, target, hold_s=period),
        residual_deg=residual_sway(trace.t, sway, trace.reference_end + RESIDUAL_AFTER_S),
        peak_sway_deg=float(sway.max()),
        peak_force_n=float(peak_force(trace.u)[:2].max()),
        fault=None if trace.fault is None else trace.fault.kind,
        sway_limit_deg=cfg.controller.limits.sway_deg,
        note=note,
        sensing=sensing,
        seed=seed,
    )


def run_all(quick: bool = False) -> list[Case]:
    """Every case; ``quick``: the longest x move and lengths ×0.7, 1, 1.3 only."""
    cases = []
    for setup in SETUPS:
        moves = setup.moves[1:2] if quick else setup.moves
        plants = [p for p in PLANTS if p[0] in ("nominal", "l ×0.7", "l ×1.3")] if quick else PLANTS
        for move in moves:
            for plant in plants:
                for controller in CONTROLLERS:
                    cases.append(run_case(setup, move, plant, controller))
    return cases


def run_sensing(quick: bool = False) -> list[Case]:
    """The sensing axis (module docstring): the longer single-axis move of each setup;
    ``quick``: delays 0 and 2, lengths ×0.7, 1, 1.3 only."""
    plants = [p for p in PLANTS if p[0] in SENSING_PLANTS]
    delays = UNTOLD_DELAYS
    if quick:
        plants = [p for p in plants if p[0] in ("nominal", "l ×0.7", "l ×1.3")]
        delays = (0, 2)
    laws = [c for c in CONTROLLERS if c.name == "ours" or c.name in SHAPED]
    return [
        run_case(setup, setup.moves[1], plant, law, (preset, delay))
        for setup in SETUPS
        for preset in SENSOR_PRESETS
        for delay in delays
        for plant in plants
        for law in laws
    ]


#: Each configuration's own sensor preset (the shipped configs').
SHIPPED_PRESETS = {"crane": "crane_camera", "inverted": "pivot_encoder"}


def _shipped_case(job: tuple) -> Case:
    """One case of :func:`run_shipped_sensing` (setup index, move, plant, delay, seed)."""
    index, move, plant, delay, seed = job
    setup = SETUPS[index]
    ours = next(c for c in CONTROLLERS if c.name == "ours")
    return run_case(setup, move, plant, ours, (SHIPPED_PRESETS[setup.name], delay), seed)


def run_shipped_sensing(quick: bool = False, workers: int = 2) -> list[Case]:
    """Ours with each configuration's own sensor preset on every move of the setup (the
    sensing axis has the longer single-axis one only), the sensing plants and untold
    delays, over :data:`NOISE_SEEDS`, on ``workers`` processes (the cases are judged on
    the simulated time, not the wall clock); ``quick``: delays 0 and 2, seed 0 only."""
    delays = (0, 2) if quick else UNTOLD_DELAYS
    seeds = NOISE_SEEDS[:1] if quick else NOISE_SEEDS
    plants = [p for p in PLANTS if p[0] in SENSING_PLANTS]
    jobs = [
        (index, move, plant, delay, seed)
        for index, setup in enumerate(SETUPS)
        for delay in delays
        for move in setup.moves
        for plant in plants
        for seed in seeds
    ]
    if workers <= 1:
        return [_shipped_case(job) for job in jobs]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(_shipped_case, jobs, chunksize=4))


def _span(values: list[float], digits: int) -> str:
    """'low–high' of ``values``, or the one value if they are all the same."""
    low, high = _num(min(values), digits), _num(max(values), digits)
    return low if low == high else f"{low}–{high}"


def _missed_cases(group: list[Case]) -> str:
    """The cases of ``group`` that miss, per move and plant: ratio and residual (a fault
    named), or, over several noise draws, how many missed and their ranges."""
    draws = len({c.seed for c in group})
    listed = []
    for key in dict.fromkeys((c.move, c.plant) for c in group):
        missing = [c for c in group if (c.move, c.plant) == key and c.misses]
        if not missing:
            continue
        name = f"{key[0]}, {key[1]}: "
        if draws == 1:
            c = missing[0]
            listed.append(name + (c.fault or f"{_num(c.ratio, 2)}×, {c.residual_deg:.3f}"))
            continue
        faults = sorted({c.fault for c in missing if c.fault})
        ok = [c for c in missing if not c.fault]
        spans = []
        if ok:
            ratios = [c.ratio for c in ok]
            residuals = [c.residual_deg for c in ok]
            spans.append(_span(ratios, 2) + "×")
            spans.append(_span(residuals, 3))
        listed.append(name + f"{len(missing)}/{draws} (" + ", ".join(spans + faults) + ")")
    return "; ".join(listed)


def shipped_sensing_rows(cases: list[Case]) -> list[str]:
    """Per configuration and untold delay: ours' misses over every move, plant and noise
    draw, the worst ratio and residual, and the cases that miss."""
    lines = [
        "| configuration | sensors, untold delay | missed | worst ratio | worst residual ° "
        "| residual median ° | the cases that miss (move, plant: ratio, residual °; "
        "over the draws: how many, and their ranges) |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for setup, label, group in _sensing_groups(cases):
        ok = [c for c in group if not c.fault]
        missing = [c for c in group if c.misses]
        listed = _missed_cases(group)
        lines.append(
            f"| {setup.name} | {label} | {len(missing)}/{len(group)} "
            f"| {_num(max((c.ratio for c in ok), default=math.inf), 2)} "
            f"| {_num(max((c.residual_deg for c in ok), default=math.inf), 3)} "
            f"| {_num(float(np.median([c.residual_deg for c in ok])) if ok else math.inf, 3)} "
            f"| {listed or '—'} |"
        )
    return lines


def _sensing_groups(cases: list[Case]):
    """(setup, sensing label, its cases) per setup and label, in the cases' order."""
    for setup in SETUPS:
        for label in dict.fromkeys(c.sensing for c in cases if c.setup == setup.name):
            yield setup, label, [c for c in cases if c.setup == setup.name and c.sensing == label]


def sensing_rows(cases: list[Case]) -> list[str]:
    """Per configuration, preset and untold delay: ours (worst over the plants) beside
    the best shaped PD, and whether the bar is met (every case within 1.2× and 0.1°,
    no fall, and on the crane never above the best shaper's residual)."""
    lines = [
        "| configuration | sensors, untold delay | ours: worst ratio | worst residual ° "
        "| missed | best shaper's worst residual ° | ours ≤ best shaper, every case "
        "| meets the bar |",
        "|---|---|---:|---:|---:|---:|---|---|",
    ]
    for setup, label, group in _sensing_groups(cases):
        ours = [c for c in group if c.controller == "ours"]
        if not ours:
            continue
        ok = [c for c in ours if not c.fault]
        worst_ratio = max((c.ratio for c in ok), default=math.inf)
        worst_residual = max((c.residual_deg for c in ok), default=math.inf)
        fell = len(ours) - len(ok)
        below = True
        best_worst = 0.0
        for c in ours:
            shaped = [
                s.residual_deg
                for s in group
                if s.controller in SHAPED and s.plant == c.plant and not s.fault
            ]
            if shaped:
                best_worst = max(best_worst, min(shaped))
                below &= not c.fault and c.residual_deg <= min(shaped)
        missed = sum(bool(c.misses) for c in ours)
        bar = missed == 0 and (below or setup.name != "crane")
        lines.append(
            f"| {setup.name} | {label} | {_num(worst_ratio, 2)} "
            f"| {_num(worst_residual, 3)} | {missed}/{len(ours)}"
            f"{f' ({fell} fell)' if fell else ''} | {best_worst:.3f} "
            f"| {'yes' if below else '**no**'} | {'yes' if bar else '**no**'} |"
        )
    return lines


# -- the report -------------------------------------------------------------------------
#: The nonlinear MPC's cases (bench/nmpc.py, about 35 s of IPOPT each): the crane's
#: longer x move with the load's mass ±30 % (issue 19's axis) and perfect sensors (the
#: peer reads the newest samples, no filter), ours beside it in the same run.
NMPC_PLANTS = ("nominal", "m_s ×0.7", "m_s ×1.3")
NMPC = Controller("NMPC (Opti + IPOPT)", NMPCPeer)


class TimedLaw:
    """A law whose steps are timed: :attr:`times` (wall clock, s, one per step); every
    other attribute is the law's."""

    def __init__(self, law) -> None:
        self.law = law
        self.times: list[float] = []

    def step(self, t: float, y) -> np.ndarray:
        started = time.perf_counter()
        u = self.law.step(t, y)
        self.times.append(time.perf_counter() - started)
        return u

    def __getattr__(self, name: str):
        return getattr(self.law, name)


def run_timed(setup: Setup, move, plant, controller: Controller) -> tuple[Case, np.ndarray]:
    """:func:`run_case` with the law's step times (s; the first step, which builds the
    NMPC's solver, left out)."""
    laws: list[TimedLaw] = []

    def make(cfg: Config) -> TimedLaw:
        laws.append(TimedLaw(controller.make(cfg)))
        return laws[-1]

    case = run_case(setup, move, plant, Controller(controller.name, make, controller.overrides))
    return case, np.array(laws[0].times[1:])


def run_nmpc() -> list[tuple[Case, np.ndarray]]:
    """Ours and the NMPC on :data:`NMPC_PLANTS`, each case with its step times."""
    setup = SETUPS[0]
    plants = [p for p in PLANTS if p[0] in NMPC_PLANTS]
    return [
        run_timed(setup, setup.moves[1], plant, controller)
        for plant in plants
        for controller in (CONTROLLERS[0], NMPC)
    ]


def nmpc_rows(results: list[tuple[Case, np.ndarray]]) -> list[str]:
    """The NMPC table: per case the outcome and the step time; per plant ours' step
    time as a share of the NMPC's (median, p99), same run."""
    rows = [
        "| plant | law | ratio | residual ° | step median / p99 ms | ours / NMPC step | misses |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    by_plant: dict[str, dict[str, np.ndarray]] = {}
    for case, times in results:
        by_plant.setdefault(case.plant, {})[case.controller] = times
    for case, times in results:
        ms = np.percentile(times, [50, 99]) * 1e3
        share = ""
        mine = by_plant[case.plant].get(CONTROLLERS[0].name)
        if case.controller == NMPC.name and mine is not None:
            ratio = np.percentile(mine, [50, 99]) / np.percentile(times, [50, 99])
            share = f"1/{1 / ratio[0]:.0f}, 1/{1 / ratio[1]:.0f}"
        rows.append(
            f"| {case.plant} | {case.controller} | {_num(case.ratio, 2)} | "
            f"{_num(case.residual_deg, 3)} | {ms[0]:.2f} / {ms[1]:.2f} | {share} | "
            f"{', '.join(case.misses) or '—'} |"
        )
    return rows


def _num(value: float, digits: int) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def case_rows(cases: list[Case]) -> list[str]:
    lines = []
    for setup in SETUPS:
        for move_name, target in setup.moves:
            group = [c for c in cases if c.setup == setup.name and c.move == move_name]
            if not group:
                continue
            lines += [
                f"#### {setup.name}, {move_name} (target {target} m, reference "
                f"{group[0].reference_s:.2f} s)",
                "",
                "| plant | controller | settle s | ratio | residual ° | peak sway ° "
                "| peak force N | miss |",
                "|---|---|---:|---:|---:|---:|---:|---|",
            ]
            for c in group:
                miss = ", ".join(c.misses)
                note = f" ({c.note})" if c.note else ""
                lines.append(
                    f"| {c.plant} | {c.controller}{note} | {_num(c.settle_s, 2)} "
                    f"| {_num(c.ratio, 2)} | {_num(c.residual_deg, 3)} "
                    f"| {_num(c.peak_sway_deg, 2)} | {_num(c.peak_force_n, 1)} "
                    f"| {'**' + miss + '**' if miss else ''} |"
                )
            lines.append("")
    return lines


def summary_rows(cases: list[Case]) -> list[str]:
    lines = [
        "| configuration | controller | worst ratio | worst residual ° | worst peak sway ° "
        "| worst peak force N | cases missed |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for setup in SETUPS:
        for controller in CONTROLLERS:
            group = [c for c in cases if c.setup == setup.name and c.controller == controller.name]
            if not group:
                continue
            fell = [c for c in group if c.fault]
            ok = [c for c in group if not c.fault]
            unsettled = sum(c.settle_s is None for c in ok)

            def worst(values, digits):
                return _num(max(values), digits) if values else "—"

            ratio = worst([c.ratio for c in ok if c.settle_s is not None], 2)
            ratio += f" ({unsettled} not settled)" if unsettled else ""
            missed = sum(bool(c.misses) for c in group)
            notes = {c.note for c in group if c.note}
            lines.append(
                f"| {setup.name} | {controller.name}{''.join(f' ({n})' for n in notes)} "
                f"| {ratio} "
                f"| {worst([c.residual_deg for c in ok], 3)} "
                f"| {worst([c.peak_sway_deg for c in ok], 2)} "
                f"| {worst([c.peak_force_n for c in ok], 1)} "
                f"| {missed}/{len(group)}{f' ({len(fell)} fell)' if fell else ''} |"
            )
    return lines


SHAPED = ("PD + ZV", "PD + ZVD", "PD + EI")


def _worst_residual(cases: list[Case], setup: str, controller: str, plant: str) -> float | None:
    """The largest residual over the moves of one (setup, controller, plant); None if any fell."""
    group = [c for c in cases if (c.setup, c.controller, c.plant) == (setup, controller, plant)]
    if not group or any(c.fault for c in group):
        return None
    return max(c.residual_deg for c in group)


def shaper_rows(cases: list[Case]) -> list[str]:
    """Per configuration and length error: our variants' residual beside the best shaper's
    (each the worst over the moves)."""
    ours = list(VARIANTS)
    lines = [
        "| configuration | plant | "
        + " | ".join(f"{n} residual °" for n in ours)
        + " | best shaper residual ° | ours ≤ best shaper |",
        "|---|---|" + "---:|" * (len(ours) + 1) + "---|",
    ]
    for setup in SETUPS:
        for name, field, _ in PLANTS:
            if field != "l":
                continue
            shaped = {
                n: r
                for n in SHAPED
                if (r := _worst_residual(cases, setup.name, n, name)) is not None
            }
            mine = [_worst_residual(cases, setup.name, n, name) for n in ours]
            if not shaped:  # every shaped case fell (the inverted pole)
                continue
            best = min(shaped, key=shaped.get)
            ok = mine[0] is not None and mine[0] <= shaped[best]
            lines.append(
                f"| {setup.name} | {name} | "
                + " | ".join(_num(m, 3) for m in mine)
                + f" | {shaped[best]:.3f} ({best}) | {'yes' if ok else '**no**'} |"
            )
    return lines


def plot(cases: list[Case], path: Path = PLOT) -> None:
    """Residual sway against the length error, the worst over the moves, per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lengths = [(name, f) for name, field, f in PLANTS if field == "l"]
    lengths.sort(key=lambda p: p[1])
    fig, axes = plt.subplots(1, len(SETUPS), figsize=(7.5 * len(SETUPS), 4.5), squeeze=False)
    for ax, setup in zip(axes[0], SETUPS, strict=True):
        for i, controller in enumerate(CONTROLLERS):
            xs, ys = [], []
            for name, factor in lengths:
                residual = _worst_residual(cases, setup.name, controller.name, name)
                if residual is not None:
                    xs.append(100 * (factor - 1))
                    ys.append(max(residual, 1e-4))
            if xs:
                style = dict(marker="os^vDPX"[i % 7], linestyle="--" if i == 1 else "-")
                ax.plot(xs, ys, label=controller.name, color=f"C{i}", **style)
        ax.axhline(MAX_RESIDUAL_DEG, color="k", linestyle=":", linewidth=1.0, label="0.1°")
        ax.set_yscale("log")
        ax.set_xlabel("simulated length error, % of the model's l")
        ax.set_ylabel("residual sway, ° (worst over the moves)")
        ax.set_title(f"{setup.name} ({setup.path}); fallen controllers not drawn")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def section(
    cases: list[Case],
    seconds: float,
    quick: bool,
    sensing: list[Case] | None = None,
    shipped: list[Case] | None = None,
) -> list[str]:
    """The quality section of bench/results.md, between its markers."""
    gains = (
        f"PD: ω_n = {SERVO_RATIO:g}·√(g/l), ζ = {SERVO_DAMPING:g}, Kp = (m_e+m_s)ω_n², "
        f"Kd = 2ζ(m_e+m_s)ω_n (crane ω_n = "
    )
    crane, inverted = (load(s).plant for s in SETUPS)
    gains += (
        f"{SERVO_RATIO * servo_sway_frequency(crane):.1f} rad/s, inverted "
        f"{SERVO_RATIO * servo_sway_frequency(inverted):.1f} rad/s); shapers designed for "
        f"√(g/l) of the model (crane {servo_sway_frequency(crane):.2f} rad/s)"
    )
    return [
        "<!-- quality:start -->",
        "## Control quality (bench/quality.py)",
        "",
        f"- {len(cases)} closed loops{' (--quick subset)' if quick else ''} in "
        f"{seconds:.0f} s; runs: " + ", ".join(f"{s.name} {s.duration:g} s" for s in SETUPS),
        f"- miss: ratio > {MAX_RATIO}, residual > {MAX_RESIDUAL_DEG}° "
        f"({RESIDUAL_AFTER_S} s after the law's own reference ends), peak sway over the "
        "limit, or a fall; ratio = settle time / plain reference duration",
        f"- {gains}",
        f"- plot: {PLOT.name} (residual against length error)",
        "",
        "### Summary",
        "",
        *summary_rows(cases),
        "",
        "Residual sway against the length error, worst over the moves (the plot's numbers):",
        "",
        *shaper_rows(cases),
        "",
        "### With real sensors and untold delays",
        "",
        f"- {len(sensing or [])} closed loops; "
        + ", ".join(f"{s.name} {s.moves[1][0]}" for s in SETUPS)
        + "; plants "
        + ", ".join(SENSING_PLANTS)
        + (" (--quick: fewer)" if quick else ""),
        "",
        *sensing_rows(sensing or []),
        "",
        "Every move with each configuration's own sensors (ours only: "
        + ", ".join(f"{s.name} {SHIPPED_PRESETS[s.name]}" for s in SETUPS)
        + f"; {len({c.seed for c in shipped or []})} noise draws (sim.seed "
        + ", ".join(str(seed) for seed in sorted({c.seed for c in shipped or []}))
        + f"); {len(shipped or [])} closed loops):",
        "",
        *shipped_sensing_rows(shipped or []),
        "",
        "### Every case (perfect sensors)",
        "",
        *case_rows(cases),
        "<!-- quality:end -->",
    ]


def section_pattern(marker: str) -> re.Pattern:
    """A section of bench/results.md: ``marker`` is ``quality``, ``nmpc``, ``hoist``,
    ``hoist_sensing`` or ``sensor_draws``."""
    return re.compile(rf"(?s)<!-- {marker}:start -->.*<!-- {marker}:end -->\n?")


def nmpc_section(results: list[tuple[Case, np.ndarray]], seconds: float) -> list[str]:
    """The NMPC section of bench/results.md, between its markers."""
    return [
        "<!-- nmpc:start -->",
        "## Against a nonlinear MPC (bench/quality.py --nmpc, bench/nmpc.py)",
        "",
        f"- the crane's {SETUPS[0].moves[1][0]} move, {SETUPS[0].duration:g} s, perfect "
        f"sensors, the load's mass ±30 %; {len(results)} closed loops in {seconds:.0f} s; "
        "step time: wall clock per step, the NMPC's first (its solver's build) left out",
        "",
        *nmpc_rows(results),
        "<!-- nmpc:end -->",
    ]


def write_section(lines: list[str], path: Path = RESULTS, marker: str = "quality") -> None:
    """Put the section (between ``<!-- marker:start/end -->``) into results.md,
    replacing the old one (or appending it)."""
    text = path.read_text() if path.exists() else ""
    block = "\n".join(lines) + "\n"
    if section_pattern(marker).search(text):
        text = section_pattern(marker).sub(lambda _: block, text)
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + block
    path.write_text(text)


def report(quick: bool = False) -> list[str]:
    """Run the benchmark, write the plot; the section's lines."""
    started = time.monotonic()
    cases = run_all(quick)
    sensing = run_sensing(quick)
    shipped = run_shipped_sensing(quick)
    plot(cases)
    return section(cases, time.monotonic() - started, quick, sensing, shipped)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a subset, for iterating")
    parser.add_argument("--nmpc", action="store_true", help="only the NMPC table")
    args = parser.parse_args(argv)
    if args.nmpc:
        started = time.monotonic()
        results = run_nmpc()
        lines = nmpc_section(results, time.monotonic() - started)
        write_section(lines, marker="nmpc")
    else:
        lines = report(args.quick)
        write_section(lines)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
