"""The hoisting crane's peers on hoist-and-travel moves: ``python -m bench.hoist_peers``.

Plays our controller (controller.AntiSwayController on the crane: the MPC about the
load's flat plan, config/crane_hoist.yaml's settings with force-mode drives, as the peers
command forces) and each peer of bench/hoist_laws.py (the IPOPT NMPC, ZVD designed for
the start length) in a closed loop with the simulated nonlinear hoisting crane and prints
a markdown table: law × scenario × load mass. The laws' model is :data:`CRANE` (a 1 kg
load); the truth's load is 0.7, 1.0 and 1.3 kg (±30 %). Perfect sensors: a law is stepped
with the true state every ``DT`` s and its force held over the period. Every law has the
same force box (:data:`LIMITS`) and the same limits of the load's path (:data:`MOVE`).

**The crane**: model.hoist.HoistParams' lab crane with the winch range of issue 19's
``config/crane_hoist.yaml``, 0.5–3 m, and controller/hoist_plan.py's ``HoistLimits``.
Positions are the load's, in the world frame: the trolley runs at z = 0, a load at rest
hangs at z = −L.

**Scenarios** (:data:`SCENARIOS`), the rope's length changing 2.5× in each: lift while
travelling (2 m of rope → 0.8 m while moving 1.5 m in x), lower while travelling
(0.8 m → 2 m), and over an obstacle, three successive targets (lift to 0.8 m while
travelling 0.5 m, travel 0.5 m, lower to 2 m while travelling 0.5 m). Each target after
the first is set when the law's own reference has arrived (a shaped one arrives later).

**The truth** is ``sim.Simulator`` with the crane (:func:`sim_plant`: RK4 of
model/hoist.py's dynamics in 2 ms substeps, its drives' forces saturating at the laws'
force box, a slack rope or the winch's end a fault that ends the run), behind the one
signature :data:`PlantStep`.

**Metrics** (:func:`measure`, on the truth):

* settle ratio: the time from the start until the load stays within 1 cm of the last
  target and under 0.1° of sway (antisway.metrics' tolerances), for at least a sway
  period at the last target's rope length before the run ends, over the load's plain
  Ruckig duration through the same targets (:func:`plain_duration`), the same denominator
  for every peer; inf when it does not settle;
* residual sway: the peak sway from bench/quality.py's 0.5 s after the law's last
  reference ends to the run's end (at least ``TAIL_PERIODS`` sway periods later);
* peak sway; the rope length's min and max; slack-rope occurrences (runs of control
  samples with the truth's rope tension ≤ 0, the tension evaluated at each sample's
  state and applied force); the law's step time around ``law.step``, median and p99: on
  the wall clock (``time.perf_counter``) and in the process's CPU time
  (``time.process_time``: the process's threads, not the machine's other work, so on a
  shared machine a preempted step does not count the other work's time; IPOPT's threads,
  if any, count).

The NMPC re-solves IPOPT every 20 ms period (~0.12 s of wall time each on an idle
machine): the whole table takes about 10 minutes, ``--peer zvd`` alone a few seconds.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from antisway.config import load_config
from antisway.metrics import residual_sway, settle_time, spread
from bench.hoist_laws import LENGTH, HoistNMPC, HoistZVD, force_box, plain_load_reference
from bench.quality import RESIDUAL_AFTER_S, ROOT
from controller import AntiSwayController
from controller.hoist_plan import HoistLimits
from controller.settings import DriveSettings, ReferenceLimits
from model import NX, SWAY, DomainError, sway_deg
from model.hoist import HoistParams, HoistPlant, hoist_functions, load_position
from sim import Simulator
from sim.settings import ActuatorSettings, SimSettings

#: The peers' model of the crane (module docstring).
CRANE = HoistParams(length_min=0.5, length_max=3.0)
LIMITS = HoistLimits()
#: The control period, s (config/hanging.yaml's crane's).
DT = 0.02
#: The load masses of the truth, as factors on the model's.
MASS_FACTORS = (0.7, 1.0, 1.3)
#: A run goes on this many sway periods (at the last target's rope length) after
#: RESIDUAL_AFTER_S past the law's last reference end: with 2 the NMPC's lowering, settled
#: at 2× the plain duration, ended before a period's hold (a settle up to ~2.5× shows).
TAIL_PERIODS = 3.0
#: A run stops at the latest this long after the plain path's end, s (a law whose
#: reference never arrives).
MAX_OVERRUN_S = 30.0

#: The truth's step: (x (10,), u (3,) N) -> x (10,) one control period later.
PlantStep = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Scenario:
    """A load at rest at ``start`` (3,) m moved through ``targets``, each (3,) m, set in turn
    when the law's reference has arrived at the one before."""

    name: str
    start: tuple[float, float, float]
    targets: tuple[tuple[float, float, float], ...]


SCENARIOS = (
    Scenario("lift while travelling", (0.0, 0.0, -2.0), ((1.5, 0.0, -0.8),)),
    Scenario("lower while travelling", (0.0, 0.0, -0.8), ((1.5, 0.0, -2.0),)),
    Scenario(
        "over an obstacle",
        (0.0, 0.0, -2.0),
        ((0.5, 0.0, -0.8), (1.0, 0.0, -0.8), (1.5, 0.0, -2.0)),
    ),
)


@dataclass(frozen=True)
class Peer:
    """A benchmarked law: ``make(params, limits, start)`` builds it on the model; ``key``
    names it on the command line."""

    name: str
    key: str
    make: Callable[[HoistParams, HoistLimits, tuple], object]


#: The load path's limits of every law: config/crane_hoist.yaml's gentle crane moves.
MOVE = ReferenceLimits(velocity=(0.5, 0.5, 0.4), acceleration=(0.5, 0.5, 0.5), jerk=(2.0, 2.0, 2.0))


def ours(params: HoistParams, limits: HoistLimits, start) -> AntiSwayController:
    """Our controller on the crane: config/crane_hoist.yaml's controller settings, its drives
    in force mode within the laws' force box, the load's path at MOVE."""
    settings = load_config(ROOT / "config" / "crane_hoist.yaml").controller
    lower, upper = force_box(limits)
    box = replace(settings.limits, force_min=tuple(lower), force_max=tuple(upper))
    force_mode = replace(settings, drive=DriveSettings(), limits=box, reference=MOVE)
    return AntiSwayController(params, force_mode)


PEERS = (
    Peer("ours", "ours", ours),
    Peer(
        "IPOPT NMPC",
        "nmpc",
        lambda params, limits, start: HoistNMPC(params, limits, start, DT, move=MOVE),
    ),
    Peer(
        "ZVD at the start length",
        "zvd",
        lambda params, limits, start: HoistZVD(params, limits, start, move=MOVE),
    ),
)


def sim_plant(truth: HoistParams, start, limits: HoistLimits = LIMITS, dt: float = DT) -> PlantStep:
    """The truth's step (:data:`PlantStep`): ``sim.Simulator`` of ``truth`` from the state
    ``start`` (10,), its drives saturating at ``limits``' force box; a fault (a slack rope,
    the winch's end, a fall) raises DomainError with the sim's reason. The x it is given is
    the one it returned last (the simulator holds the state)."""
    lower, upper = force_box(limits)
    drives = ActuatorSettings(force_min=tuple(lower), force_max=tuple(upper))
    return simulated(Simulator(truth, SimSettings(initial_state=tuple(start), actuator=drives), dt))


def simulated(sim: Simulator) -> PlantStep:
    """``sim``'s step as a :data:`PlantStep` (its fault raised as DomainError: the run
    ends there)."""

    def step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        sim.step(u)
        if sim.fault is not None:
            raise DomainError(f"{sim.fault.kind}: {sim.fault.reason}")
        return sim.state

    return step


def start_state(scenario: Scenario) -> np.ndarray:
    """The crane's state (10,) at rest with its load at the scenario's start."""
    x = np.zeros(NX)
    x[:2], x[LENGTH] = scenario.start[:2], -scenario.start[2]
    return x


@dataclass(frozen=True)
class HoistTrace:
    """One closed loop, one row per control step.

    Attributes:
        t: (n,) s. x: (n, 10) the true state at t. u: (n, 3) N the force applied from t.
        tension: (n,) N the truth's rope tension at (x, u); ≤ 0 is slack.
        step_s: (n,) the law's step's wall time, s.
        step_cpu_s: (n,) the law's step's process CPU time, s.
        reference_end: when the law's last reference arrived, s.
        fault: None, or why the run ended early (the rope left the model's domain).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    tension: np.ndarray
    step_s: np.ndarray
    step_cpu_s: np.ndarray
    reference_end: float
    fault: str | None = None


def sway_period(length: float, g: float) -> float:
    """2π√(L/g), s: the sway period of a load on a rope ``length`` m long."""
    return 2 * math.pi * math.sqrt(length / g)


def plain_duration(params: HoistParams, scenario: Scenario) -> float:
    """The load's plain Ruckig path at MOVE through the scenario's targets, each from rest, s."""
    ref = plain_load_reference(params, scenario.start, MOVE)
    for target in scenario.targets:
        ref.set_target(ref.end_time(), target)
    return ref.end_time()


def run(
    law,
    scenario: Scenario,
    truth: HoistParams,
    dt: float = DT,
    plant_step: PlantStep | None = None,
    until: float | None = None,
) -> HoistTrace:
    """Play ``law`` on the truth from rest at the scenario's start through its targets,
    until TAIL_PERIODS sway periods after RESIDUAL_AFTER_S past the law's last reference
    end (at most MAX_OVERRUN_S past the plain path's end, or ``until`` s if given).

    Args:
        law: ``set_target(position, limits=None, t=None)``, ``step(t, x) -> u (3,)`` N
            and ``reference.end_time()``.
        scenario: where the load starts and the targets.
        truth: the simulated crane.
        dt: the control period, s.
        plant_step: the truth's step (default :func:`sim_plant` of ``truth`` at dt).
        until: the latest step's time, s (None: the runner's own end).
    """
    tension_of = hoist_functions().tension
    p = truth.as_vector()
    x = start_state(scenario)
    plant_step = plant_step or sim_plant(truth, x, dt=dt)
    tail = RESIDUAL_AFTER_S + TAIL_PERIODS * sway_period(-scenario.targets[-1][2], truth.g)
    last = plain_duration(truth, scenario) + MAX_OVERRUN_S if until is None else until
    pending = list(scenario.targets)
    law.set_target(pending.pop(0))
    rows: list[tuple] = []
    fault, k = None, 0
    while True:
        t = k * dt
        # The law starts its first move at its first step: until then its reference rests.
        end = law.reference.end_time() if rows else math.inf
        if pending and t >= end - 1e-9:
            law.set_target(pending.pop(0), t=t)
        elif (not pending and t >= end + tail) or t > last:
            break
        start, cpu = time.perf_counter(), time.process_time()
        u = np.asarray(law.step(t, x), dtype=float)
        elapsed, used = time.perf_counter() - start, time.process_time() - cpu
        rows.append((t, x, u, float(tension_of(x, u, ca.DM.zeros(3), p)), elapsed, used))
        try:
            x = plant_step(x, u)
            if not np.all(np.isfinite(x)):
                raise DomainError("the state is not finite")
            HoistPlant.check_rope(x[LENGTH], *x[SWAY])
        except DomainError as exc:
            fault = f"at t = {t + dt:.3f} s: {exc}"
            break
        k += 1
    t, xs, us, tension, step_s, cpu_s = (np.array(column) for column in zip(*rows, strict=True))
    return HoistTrace(t, xs, us, tension, step_s, cpu_s, law.reference.end_time(), fault)


@dataclass(frozen=True)
class HoistMetrics:
    """A run's outcome on the truth (module docstring).

    Attributes:
        settle_ratio: settle time over the plain duration; inf if it did not settle.
        residual_deg, peak_deg: sway, degrees.
        length_min, length_max: the rope's shortest and longest, m.
        slack: slack-rope occurrences (runs of samples with tension ≤ 0).
        step_median_us, step_p99_us: the law's step time on the wall clock, µs.
        cpu_median_us, cpu_p99_us: the same in the process's CPU time, µs.
        fault: why the run ended early, or None.
        failed_solves: the law's solves that did not succeed (None: it solves nothing).
    """

    settle_ratio: float
    residual_deg: float
    peak_deg: float
    length_min: float
    length_max: float
    slack: int
    step_median_us: float
    step_p99_us: float
    cpu_median_us: float
    cpu_p99_us: float
    fault: str | None
    failed_solves: int | None = None


def slack_runs(tension) -> int:
    """How many runs of consecutive samples have ``tension`` (n,) N ≤ 0."""
    slack = np.asarray(tension) <= 0.0
    return int(np.count_nonzero(slack[1:] & ~slack[:-1]) + (slack.size > 0 and slack[0]))


def measure(trace: HoistTrace, target, plain_s: float, g: float) -> HoistMetrics:
    """The metrics of ``trace`` for a load placed at ``target`` (3,) m, over a plain path of
    ``plain_s`` s, under gravity g m/s² (its sway period at the target's rope length is
    the settle's hold)."""
    sway = sway_deg(trace.x, trace.x[:, LENGTH])
    settle = settle_time(
        trace.t,
        load_position(trace.x),
        sway,
        target,
        hold_s=sway_period(-target[2], g),
    )
    step, cpu = spread(trace.step_s * 1e6), spread(trace.step_cpu_s * 1e6)
    return HoistMetrics(
        settle_ratio=math.inf if settle is None or trace.fault else settle / plain_s,
        residual_deg=residual_sway(trace.t, sway, trace.reference_end + RESIDUAL_AFTER_S),
        peak_deg=float(sway.max()),
        length_min=float(trace.x[:, LENGTH].min()),
        length_max=float(trace.x[:, LENGTH].max()),
        slack=slack_runs(trace.tension),
        step_median_us=step.median,
        step_p99_us=step.p99,
        cpu_median_us=cpu.median,
        cpu_p99_us=cpu.p99,
        fault=trace.fault,
    )


def run_case(peer: Peer, scenario: Scenario, mass_factor: float) -> HoistMetrics:
    """One peer on one scenario with the truth's load ``mass_factor`` × the model's."""
    truth = replace(CRANE, m_s=mass_factor * CRANE.m_s)
    law = peer.make(CRANE, LIMITS, scenario.start)
    trace = run(law, scenario, truth)
    metrics = measure(trace, scenario.targets[-1], plain_duration(CRANE, scenario), CRANE.g)
    return replace(metrics, failed_solves=getattr(law, "failures", None))


def table_row(peer: str, scenario: str, mass_kg: float, m: HoistMetrics) -> str:
    """One markdown row of the table (:func:`main`)."""
    ratio = "not settled" if math.isinf(m.settle_ratio) else f"{m.settle_ratio:.2f}"
    note = f" ({m.fault})" if m.fault else ""
    failed = "–" if m.failed_solves is None else str(m.failed_solves)
    return (
        f"| {peer} | {scenario} | {mass_kg:.1f} | {ratio}{note} | {m.residual_deg:.3f} | "
        f"{m.peak_deg:.2f} | {m.length_min:.3f}–{m.length_max:.3f} | {m.slack} | "
        f"{m.step_median_us:,.0f} / {m.step_p99_us:,.0f} | "
        f"{m.cpu_median_us:,.0f} / {m.cpu_p99_us:,.0f} | {failed} |"
    )


HEADER = (
    "| peer | scenario | load kg | settle ratio | residual ° | peak ° | rope m | slack | "
    "step wall median / p99 µs | step CPU median / p99 µs | failed solves |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


def fixed_rope_step_us(steps: int = 600) -> tuple[float, float, float, float]:
    """Our step's time on the fixed-rope crane (config/hanging.yaml, perfect sensors, its
    load 0.8 m along x and back), median and p99 µs on the wall clock, then in CPU time:
    the step the hoisting crane's is held to (issue 19: within 1.5×), measured in the same
    run."""
    cfg = load_config(ROOT / "config" / "hanging.yaml", ["sensors.preset=perfect"])
    sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)
    ctl.set_target((0.8, 0.0, 0.0))
    times, cpu_times = [], []
    for k in range(steps):
        if k == steps // 2:
            ctl.set_target((0.0, 0.0, 0.0))
        start, cpu = time.perf_counter(), time.process_time()
        u = ctl.step(sim.t, sim.measure())
        times.append(time.perf_counter() - start)
        cpu_times.append(time.process_time() - cpu)
        sim.step(u)
    step, used = spread(np.array(times) * 1e6), spread(np.array(cpu_times) * 1e6)
    return step.median, step.p99, used.median, used.p99


def rows(peers=PEERS):
    """The table's rows (markdown, one string each, :data:`HEADER` first), as they are
    measured: each law on each scenario and load mass, ours' followed by our step on the
    fixed-rope crane, so the machine's load is alike for the two."""
    yield HEADER
    for peer in peers:
        for scenario in SCENARIOS:
            for factor in MASS_FACTORS:
                metrics = run_case(peer, scenario, factor)
                yield table_row(peer.name, scenario.name, factor * CRANE.m_s, metrics)
        if peer.key == "ours":
            median, p99, cpu_median, cpu_p99 = fixed_rope_step_us()
            yield (
                "| ours, fixed rope (config/hanging.yaml, perfect sensors: the step the "
                "hoist's is held to) | 0.8 m along x and back | – | – | – | – | – | – | "
                f"{median:,.0f} / {p99:,.0f} | {cpu_median:,.0f} / {cpu_p99:,.0f} | – |"
            )


def section() -> list[str]:
    """The hoisting crane's section of bench/results.md (``make bench``), between its
    markers."""
    started = time.monotonic()
    table = list(rows())
    return [
        "<!-- hoist:start -->",
        "## The hoisting crane against an NMPC and ZVD (bench/hoist_peers.py)",
        "",
        f"- hoist-and-travel moves, the rope 2.5×, perfect sensors, the load's mass ±30 %; "
        f"{len(table) - 2} closed loops in {time.monotonic() - started:.0f} s; settle over the "
        "load's plain Ruckig duration; step time per step, on the wall clock and in the "
        "process's CPU time",
        "",
        *table,
        "<!-- hoist:end -->",
    ]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument(
        "--peer",
        action="append",
        choices=[p.key for p in PEERS],
        help="run only this peer (repeatable; default: all)",
    )
    args = parser.parse_args(argv)
    for row in rows([p for p in PEERS if args.peer is None or p.key in args.peer]):
        print(row, flush=True)


if __name__ == "__main__":
    main()
