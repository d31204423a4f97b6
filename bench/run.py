"""The benchmarks, in one run so ratios are fair: ``python -m bench.run`` (``make bench``).

The speed benchmark below, then the control-quality benchmark (bench/quality.py,
``--no-quality`` skips it, and the hoisting crane's against its NMPC and ZVD,
bench/hoist_peers.py, and with real sensors and untold delays, bench/hoist_sensing.py;
then random sway sensors, plants and moves, bench/sensor_draws.py).
``--only step`` runs only the MPC step-time table, with fewer episodes, and prints it
without writing results.md: a quick re-measure.

Every MPC runs in its own closed loop with the nonlinear simulator, the same move
(0.5 m along x from a 5° tilt about x), episode after episode, interleaved across
the MPCs so machine drift hits them alike. Times are wall-clock
(``time.perf_counter_ns``) around the call named in each row; see bench/README.md.
Writes bench/results.md and prints it.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import importlib.metadata
import os
import platform
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
from ruckig import InputParameter, Ruckig, Trajectory

from antisway.bus import free_port
from antisway.config import Config, load_config
from antisway.metrics import spread
from bench import hoist_peers, hoist_sensing, quality, sensor_draws
from bench.episode import CONFIG, EPISODE_S, TARGET, TILT_DEG, Episode, run_episode, us
from bench.peers import (
    RateProblem,
    SparseOSQPPeer,
    TinyMPCPeer,
    TrackingProblem,
    quiet_stdout,
)
from bench.shaping import NewestSamples
from controller import AntiSwayController
from controller.reference import Reference
from controller.solver import osqp_settings
from model import POS, SWAY, VEL

EPISODES = 4  # timed episodes per MPC
QUICK_EPISODES = 2  # with --only step
TINYMPC_RHO = 0.03
TINYMPC_SETTINGS = dict(abs_pri_tol=1e-4, abs_dua_tol=1e-4, max_iter=500, check_termination=1)
RESULTS = Path(__file__).with_name("results.md")


def ints(values) -> str:
    v = np.asarray(values)
    return f"{np.median(v):.0f}/{np.percentile(v, 99):.0f}/{v.max():.0f}"


# -- the closed loops -------------------------------------------------------------------
def ours(cfg: Config, fit_in_step: bool = True):
    """Our controller: the runner times ctl.step(t, x); the split is measured off the clock.
    ``fit_in_step`` False: the length fit and its re-tune run between the steps, off the
    clock (``adapt_in_step=False``, as the node does on another thread)."""
    ctl = AntiSwayController(cfg.plant, cfg.controller, cfg.sensors, adapt_in_step=fit_in_step)
    extra = {"sample_ns": []}
    N, dt = cfg.controller.horizon, cfg.controller.dt

    def after_step(k, t, c):
        if not fit_in_step:
            c.adapt()
        sample_ns = 0
        if t < c.reference.end_time():  # the step sampled (it caches the reference at rest)
            t1 = time.perf_counter_ns()  # the same sampling again, to split the step
            c.reference.sample(t, dt, N)
            sample_ns = time.perf_counter_ns() - t1
        extra["sample_ns"].append(sample_ns)

    return ctl, after_step, extra


class PeerLaw:
    """A peer on a problem of bench/peers.py as a control law for the runner: the
    reference, the QP's state reference, the solver's step (state and reference in,
    first input out, timed into ``extra``), the force and its clip; the runner times
    the whole step."""

    def __init__(
        self, cfg: Config, problem: RateProblem | TrackingProblem, solver, iterations, extra
    ):
        self.reference = Reference(cfg.controller.reference, cfg.controller.limits, np.zeros(3))
        self._problem, self.solver, self._iterations = problem, solver, iterations
        self._limits = cfg.controller.limits
        self._dt = cfg.controller.dt
        self._pending = None
        self._started = False
        self._u_prev = problem.u_op.copy()
        self._seen = NewestSamples().state
        self.extra = extra

    def set_target(self, position, limits=None, t=None):
        if not self._started:
            self._pending = (position, limits)
        else:
            self.reference.set_target(t, position, limits)

    def step(self, t, y):
        problem = self._problem
        x = self._seen(y)
        if not self._started:
            self.reference.reset(t, x[POS], x[VEL])
            if self._pending is not None:
                self.reference.set_target(t, *self._pending)
            self._started = True
        xi_ref = problem.xi_ref(self.reference.sample(t, self._dt, problem.N))
        xi0 = problem.xi0(x, self._u_prev)
        t0 = time.perf_counter_ns()
        w = self.solver.step(xi0, xi_ref)
        self.extra["solver_ns"].append(time.perf_counter_ns() - t0)
        u = np.clip(problem.force(w, self._u_prev), self._limits.force_min, self._limits.force_max)
        self._u_prev = u
        n, solved = self._iterations(self.solver)
        self.extra["iterations"].append(n)
        self.extra["solved"].append(solved)
        return u


def peer(cfg: Config, problem: RateProblem | TrackingProblem, make_solver):
    solver, iterations = make_solver()
    extra = {"solver_ns": [], "iterations": [], "solved": []}
    return PeerLaw(cfg, problem, solver, iterations, extra), None, extra


def tinympc_law(cfg, problem, direct: bool = False):
    return peer(
        cfg,
        problem,
        lambda: (
            TinyMPCPeer(problem, TINYMPC_RHO, direct=direct, **TINYMPC_SETTINGS),
            lambda s: (s.iterations, s.solved),
        ),
    )


def sparse_settings(cfg: Config) -> dict:
    """Our solver settings (warm start, eps 1e-4, fixed adaptive-rho interval,
    check_termination 5, no polishing) without the time limit, and OSQP's default
    iteration cap, so the textbook peer's closed loop is its converged answer."""
    s = osqp_settings(cfg.controller.solver, cfg.controller.dt)
    s.pop("time_limit")
    s["max_iter"] = 4000
    return s


def sparse_law(cfg, problem):
    return peer(
        cfg,
        problem,
        lambda: (
            SparseOSQPPeer(problem, sparse_settings(cfg)),
            lambda s: (s.result.info.iter, s.result.info.status_val == 1),
        ),
    )


# -- micro-benchmarks -----------------------------------------------------------------
def ruckig_rows(cfg: Config, repeats: int) -> list[tuple]:
    lim = cfg.controller.reference
    otg, traj = Ruckig(3), Trajectory(3)
    rng = np.random.default_rng(0)
    calc_ns = []
    for _ in range(repeats):
        inp = InputParameter(3)
        inp.current_position = list(rng.uniform(-0.5, 0.5, 3))
        inp.current_velocity = list(rng.uniform(-0.3, 0.3, 3))
        inp.target_position = list(rng.uniform(-0.5, 0.5, 3))
        inp.max_velocity, inp.max_acceleration = list(lim.velocity), list(lim.acceleration)
        inp.max_jerk = list(lim.jerk)
        t0 = time.perf_counter_ns()
        otg.calculate(inp, traj)
        calc_ns.append(time.perf_counter_ns() - t0)

    N, dt = cfg.controller.horizon, cfg.controller.dt
    reference = Reference(lim, cfg.controller.limits, np.zeros(3))
    duration = reference.set_target(0.0, TARGET)
    inp = InputParameter(3)
    inp.current_position, inp.target_position = [0.0, 0.0, 0.0], list(TARGET)
    inp.max_velocity, inp.max_acceleration = list(lim.velocity), list(lim.acceleration)
    inp.max_jerk = list(lim.jerk)
    otg.calculate(inp, traj)
    vec_ns, loop_ns = [], []
    for t0_s in np.linspace(0.0, duration, repeats):
        t0 = time.perf_counter_ns()
        reference.sample(t0_s, dt, N)
        vec_ns.append(time.perf_counter_ns() - t0)
        t0 = time.perf_counter_ns()
        for k in range(N + 1):
            traj.at_time(min(t0_s + k * dt, duration))
        loop_ns.append(time.perf_counter_ns() - t0)
    return [
        ("Ruckig calculate, 3 DoF, state to state", *spread(us(calc_ns)), "", ""),
        (
            f"Reference.sample: vectorised, {N + 1} samples",
            *spread(us(vec_ns)),
            "",
            "position, velocity, acceleration and jerk",
        ),
        (
            f"Trajectory.at_time x {N + 1}",
            *spread(us(loop_ns)),
            "",
            "position, velocity, acceleration only",
        ),
    ]


def zenoh_echo(endpoint: str, rig: str) -> None:
    """The echo process: every ``state`` sample goes straight back on ``cmd``."""
    from antisway.bus import declare_publisher, keys, open_session
    from antisway.config import BusSettings

    bus = BusSettings(rig=rig, listen=(endpoint,), connect=(endpoint,))
    session = open_session(bus, listen=True)
    k = keys(rig)
    pub = declare_publisher(session, k.cmd, "cmd")
    session.declare_subscriber(k.state, lambda s: pub.put(s.payload.to_bytes()))
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes our stdin
    session.close()


def zenoh_rows(repeats: int) -> list[tuple]:
    from antisway.bus import declare_publisher, keys, open_session
    from antisway.config import BusSettings
    from antisway.messages import State, encode

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rig = f"bench{os.getpid()}"
    echo = subprocess.Popen(
        [sys.executable, "-m", "bench.run", "--zenoh-echo", endpoint, rig],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    session = None
    try:
        if echo.stdout.readline().strip() != "ready":
            raise RuntimeError("the Zenoh echo process did not start")
        bus = BusSettings(rig=rig, listen=(endpoint,), connect=(endpoint,))
        session = open_session(bus, listen=False)
        k = keys(rig)
        got = threading.Event()
        session.declare_subscriber(k.cmd, lambda s: got.set())
        pub = declare_publisher(session, k.state, "state")
        x = [0.1234567891234] * 10
        payload = encode(State.perfect(seq=123456, t=12.345, x=x))
        deadline = time.monotonic() + 10.0
        while not got.is_set():  # until the route is up
            if time.monotonic() > deadline:
                raise RuntimeError("no echo from the Zenoh echo process within 10 s")
            pub.put(payload)
            got.wait(0.05)
        rtt_ns = []
        for i in range(repeats + 200):
            got.clear()
            t0 = time.perf_counter_ns()
            pub.put(payload)
            if not got.wait(1.0):
                raise RuntimeError("a Zenoh round trip took over 1 s")
            if i >= 200:
                rtt_ns.append(time.perf_counter_ns() - t0)
    finally:
        if session is not None:
            session.close()
        echo.stdin.close()
        try:
            echo.wait(5)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait()
    return [
        (
            "Zenoh round trip, two peer sessions, two processes, loopback",
            *spread(us(rtt_ns)),
            "",
            f"`state` JSON ({len(payload)} B) out, same back; express; Python callbacks",
        )
    ]


# -- the report -------------------------------------------------------------------------
def machine() -> list[str]:
    cpu = "unknown"
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            cpu = line.split(":", 1)[1].strip()
            break
    versions = []
    for pkg in ("osqp", "tinympc", "ruckig", "eclipse-zenoh", "numpy", "scipy", "casadi"):
        try:
            versions.append(f"{pkg} {importlib.metadata.version(pkg)}")
        except importlib.metadata.PackageNotFoundError:
            versions.append(f"{pkg} not installed")
    return [
        f"- date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"- machine: {os.cpu_count()} CPUs (nproc {len(os.sched_getaffinity(0))}), {cpu}, "
        f"{platform.system()} {platform.release()}",
        f"- Python {platform.python_version()}; {', '.join(versions)}",
        "- load average (1, 5, 15 min) at the end: "
        + ", ".join(f"{v:.2f}" for v in os.getloadavg())
        + " (other work on the machine inflates every number; the ratios are fairer)",
    ]


def table(rows: list[tuple]) -> list[str]:
    lines = [
        "| what | median µs | p99 µs | max µs | ratio of medians vs TinyMPC (Δu form) | notes |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for what, med, p99, mx, ratio, notes in rows:
        lines.append(f"| {what} | {med:.1f} | {p99:.1f} | {mx:.1f} | {ratio} | {notes} |")
    return lines


def outcome(cfg: Config, eps: list[Episode]) -> str:
    first = eps[0].outcome(cfg)
    max_sway, error_mm, final_sway, saturated, fault = first
    same = all(e.outcome(cfg)[:2] == first[:2] for e in eps)
    return (
        f"closed loop: max sway {max_sway:.2f}°, final error {error_mm:.2f} mm, "
        f"final sway {final_sway:.3f}°, {saturated} steps at a force limit"
        + (f", FAULT {fault}" if fault else "")
        + ("" if same else " (episodes differ!)")
    )


def quotient(a: float, b: float) -> str:
    """a / b to two decimals (two significant digits below 0.1), "n/a" where b is not
    positive."""
    if b <= 0:
        return "n/a"
    q = a / b
    return f"{q:.2f}" if q >= 0.1 else f"{q:.2g}"


def osqp_text(iterations) -> str:
    """OSQP's iterations per step, and how many steps ran no solve (iterations 0)."""
    skipped = int(np.count_nonzero(np.asarray(iterations) == 0))
    return f"OSQP iterations median/p99/max {ints(iterations)}" + (
        f" ({skipped} steps without a solve)" if skipped else ""
    )


def step_table(cfg: Config, n_episodes: int) -> tuple[list[tuple], list[str], int]:
    """The MPC step-time rows: every MPC in its own closed loop, ``n_episodes`` timed
    episodes each after one warm-up, interleaved. Returns (rows, notes, steps per MPC)."""
    # The first landing's controller (issue 11's new parts off), for the before/after; the
    # peers pose its end-effector-tracking problem, the same QP.
    before = dataclasses.replace(
        cfg,
        controller=dataclasses.replace(
            cfg.controller,
            plan=dataclasses.replace(cfg.controller.plan, payload=False, adapt_length=False),
        ),
    )
    problem = RateProblem.build(before.plant, before.controller)
    plain = TrackingProblem.build(before.plant, before.controller)
    # Without the Kalman filter, as TinyMPC and the sparse peer run: the like-for-like row.
    no_filter = dataclasses.replace(
        cfg,
        controller=dataclasses.replace(
            cfg.controller,
            estimator=dataclasses.replace(cfg.controller.estimator, enabled=False),
        ),
    )
    loops = {
        "ours": lambda: ours(cfg),
        "ours_fit_apart": lambda: ours(cfg, fit_in_step=False),
        "ours_no_filter": lambda: ours(no_filter),
        "ours_before": lambda: ours(before),
        "sparse": lambda: sparse_law(cfg, problem),
    }
    notes = []
    try:
        with quiet_stdout():
            TinyMPCPeer(problem, TINYMPC_RHO, **TINYMPC_SETTINGS)
        loops["tinympc"] = lambda: tinympc_law(cfg, problem)
        loops["tinympc_plain"] = lambda: tinympc_law(cfg, plain)
        loops["tinympc_plain_direct"] = lambda: tinympc_law(cfg, plain, direct=True)
    except Exception as exc:  # the bench must run without TinyMPC
        notes.append(
            f"**TinyMPC unavailable** ({type(exc).__name__}: {exc}); its rows are missing."
        )

    episodes: dict[str, list[Episode]] = {name: [] for name in loops}
    with quiet_stdout():  # TinyMPC's C++ core prints a line on every solve
        for make in loops.values():  # warm-up: one episode each, not recorded
            run_episode(cfg, make)
        for _ in range(n_episodes):
            for name, make in loops.items():
                episodes[name].append(run_episode(cfg, make))

    def pooled(name, key="step_ns"):
        """One value per timed step over the episodes: the law's own record (extra) of
        ``key`` if it keeps one (the peers' iterations), else the Trace's field."""
        eps = episodes[name]
        if key in eps[0].extra:
            return [v for e in eps for v in e.extra[key]]
        return [v for e in eps for v in getattr(e.trace, key)]

    n_steps = len(pooled("ours"))
    tiny_median = (
        float(np.median(us(pooled("tinympc", "solver_ns")))) if "tinympc" in loops else 0.0
    )

    def ratio(values_us):
        return quotient(float(np.median(values_us)), tiny_median)

    rows = []
    step = us(pooled("ours"))

    def ours_over(values_us) -> str:
        """Our step's median and p99 over those of ``values_us``."""
        return (
            f"median {quotient(np.median(step), np.median(values_us))}, p99 "
            f"{quotient(np.percentile(step, 99), np.percentile(values_us, 99))}"
        )

    sample, solve = us(pooled("ours", "sample_ns")), np.asarray(pooled("ours", "solve_time_us"))
    laws = Counter(law for e in episodes["ours"] for law in e.trace.laws)
    law_text = " / ".join(f"{k} {laws[k]}" for k in sorted(laws))
    rows.append(
        (
            "**ours**: MPC step ctl.step(t, x) (state in, force out)",
            *spread(step),
            ratio(step),
            f"{osqp_text(pooled('ours', 'iterations'))}; "
            f"laws {law_text}; {outcome(cfg, episodes['ours'])}",
        )
    )
    apart = us(pooled("ours_fit_apart"))
    rows.append(
        (
            "  ours, the length fit between the steps (adapt_in_step=False, as the node)",
            *spread(apart),
            ratio(apart),
            f"{osqp_text(pooled('ours_fit_apart', 'iterations'))}; "
            f"{outcome(cfg, episodes['ours_fit_apart'])}",
        )
    )
    bare = us(pooled("ours_no_filter"))
    rows.append(
        (
            "  ours, estimator off (no Kalman filter, like the peers)",
            *spread(bare),
            ratio(bare),
            f"{osqp_text(pooled('ours_no_filter', 'iterations'))}; "
            f"{outcome(no_filter, episodes['ours_no_filter'])}",
        )
    )
    first = us(pooled("ours_before"))
    rows.append(
        (
            "  ours, new parts off (the first landing's: end-effector reference, no plan)",
            *spread(first),
            ratio(first),
            f"ours / this: {ours_over(first)}; {outcome(before, episodes['ours_before'])}",
        )
    )
    rows.append(("  ours: reference sampling (ctl.reference.sample)", *spread(sample), "", ""))
    rows.append(
        (
            "  ours: OSQP solve (its own run time)",
            *spread(solve),
            "",
            "stats.solve_time_us (0 on a step without a solve)",
        )
    )
    rows.append(
        (
            "  ours: the rest (step − sampling − OSQP run time)",
            *spread(step - sample - solve),
            "",
            "feed-forward, bound shift, update(), warm start, clip, stats",
        )
    )
    sway_mm = 1e3 * plain.x_max[SWAY][0]
    peers = (
        (
            "tinympc",
            "TinyMPC 0.0.8, Δu-form QP (13 states, ours with the force-rate cost)",
            "set_x0 + set_x_ref + solve + read u0",
            "QP: RateProblem (bench/peers.py)",
        ),
        (
            "tinympc_plain",
            "TinyMPC 0.0.8, plain 10-state tracking QP (no force-rate cost)",
            "set_x0 + set_x_ref + solve + read u0",
            "QP: TrackingProblem: the plant's 10 states, input force − u_op, our Q and R, "
            "no force-rate cost, no force reference, force box on the input, sway box "
            f"±{sway_mm:.0f} mm (l·sin {cfg.controller.limits.sway_deg:g}°) on x_AB, y_AB",
        ),
        (
            "tinympc_plain_direct",
            "TinyMPC 0.0.8, plain 10-state tracking QP, its pybind object called directly",
            "set_x0 + set_x_ref + solve + read u0, without the Python wrapper's checks and copies",
            "QP: TrackingProblem, as the row above",
        ),
        (
            "sparse",
            "sparse OSQP (textbook), Δu-form QP",
            "update(q, l, u) + solve + read u0",
            "QP: RateProblem",
        ),
    )
    for name, label, what, qp in peers:
        if name not in loops:
            continue
        s = us(pooled(name, "solver_ns"))
        full = us(pooled(name))
        solved = np.asarray(pooled(name, "solved"), dtype=bool)
        unsolved = f"{np.count_nonzero(~solved)} steps not converged"
        if not solved.all() and solved.any():  # the cap sets the p99: the rest's, for fairness
            unsolved += f" (p99 of the converged ones {np.percentile(s[solved], 99):.1f} µs)"
        rows.append(
            (
                f"**{label}**: {what}",
                *spread(s),
                ratio(s),
                f"{qp}; ours' step / this: {ours_over(s)}; "
                f"iterations median/p99/max {ints(pooled(name, 'iterations'))}; "
                f"{unsolved}; {outcome(cfg, episodes[name])}",
            )
        )
        rows.append(
            (
                f"  {label}: full step (sampling + reference + solver + clip)",
                *spread(full),
                ratio(full),
                f"comparable to ours' ctl.step; ours' step / this: {ours_over(full)}",
            )
        )
    sim_ns = us([v for eps in episodes.values() for e in eps for v in e.trace.sim_ns])
    rows.append(
        (
            "Simulator.step (default: RK4, 10 substeps, compiled C; with the sensors)",
            *spread(sim_ns),
            "",
            f"{len(sim_ns)} steps, all loops",
        )
    )
    return rows, notes, n_steps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        help=f"timed episodes per MPC (default {EPISODES}; {QUICK_EPISODES} with --only step)",
    )
    parser.add_argument(
        "--only",
        choices=["step"],
        help="step: only the MPC step-time table, printed, results.md untouched",
    )
    parser.add_argument(
        "--codegen", action="store_true", help="also run bench/codegen.py (builds C code)"
    )
    parser.add_argument(
        "--no-quality",
        action="store_true",
        help="skip the control-quality benchmark (bench/quality.py; results.md keeps its "
        "last section)",
    )
    parser.add_argument(
        "--quality-quick", action="store_true", help="the quality benchmark's --quick subset"
    )
    parser.add_argument(
        "--zenoh-echo", nargs=2, metavar=("ENDPOINT", "RIG"), help=argparse.SUPPRESS
    )
    parser.add_argument(
        "--no-latency", action="store_true", help="skip the loop-latency table (bench/latency.py)"
    )
    parser.add_argument(
        "--latency-duration", type=float, default=60.0, metavar="S", help="seconds per latency row"
    )
    args = parser.parse_args(argv)
    if args.zenoh_echo:
        zenoh_echo(*args.zenoh_echo)
        return 0
    n_episodes = args.episodes
    if n_episodes is None:
        n_episodes = QUICK_EPISODES if args.only == "step" else EPISODES
    if n_episodes < 1:
        parser.error(f"--episodes must be at least 1 (got {n_episodes})")

    started = time.monotonic()
    cfg = load_config(CONFIG, ["sensors.preset=perfect"])  # the peers take the whole state
    rows, notes, n_steps = step_table(cfg, n_episodes)

    def header() -> list[str]:
        return [
            *machine(),
            f"- plant {cfg.plant}; dt {cfg.controller.dt * 1e3:g} ms, horizon "
            f"{cfg.controller.horizon}; move {TARGET} m from {TILT_DEG}° tilt about x, "
            f"{EPISODE_S} s per episode; {n_steps} timed steps per MPC after one warm-up "
            f"episode, episodes interleaved",
            f"- TinyMPC: ρ = {TINYMPC_RHO}, {TINYMPC_SETTINGS}, given Q − ρI and R − ρI; "
            "peers' problems: bench/peers.py",
            f"- bench wall time {time.monotonic() - started:.0f} s",
            *(f"- {n}" for n in notes),
        ]

    if args.only == "step":
        print(
            "\n".join(
                [
                    "# MPC step times (python -m bench.run --only step)",
                    "",
                    *header(),
                    "",
                    *table(rows),
                ]
            )
        )
        return 0
    rows += ruckig_rows(cfg, 2000)
    try:
        rows += zenoh_rows(2000)
    except Exception as exc:
        notes.append(f"**Zenoh round trip failed**: {type(exc).__name__}: {exc}")
    latency_lines: list[str] = []
    if not args.no_latency:
        from bench import latency

        latency_lines = ["", *latency.table(args.latency_duration)]
    from bench import node_phases

    latency_lines += ["", *node_phases.table(), "", *node_phases.retarget_table()]
    codegen_lines: list[str] = []
    if args.codegen:
        from bench import codegen

        codegen_lines = codegen.report(cfg)

    lines = [
        "# Benchmark results",
        "",
        *header(),
        "",
        *table(rows),
        *latency_lines,
        "",
        *codegen_lines,
    ]
    text = "\n".join(lines) + "\n"
    old = RESULTS.read_text() if RESULTS.exists() else ""
    markers = ("quality", "nmpc", "hoist", "hoist_sensing", "sensor_draws")
    kept = {m: quality.section_pattern(m).search(old) for m in markers}
    RESULTS.write_text(text)
    print(text)
    if not args.no_quality:  # after the timing, which it would disturb
        section = quality.report(args.quality_quick)
        quality.write_section(section)
        print("\n".join(section))
        started = time.monotonic()
        results = quality.run_nmpc()
        section = quality.nmpc_section(results, time.monotonic() - started)
        quality.write_section(section, marker="nmpc")
        print("\n".join(section))
        section = hoist_peers.section()
        quality.write_section(section, marker="hoist")
        print("\n".join(section))
        section = hoist_sensing.section()
        quality.write_section(section, marker="hoist_sensing")
        print("\n".join(section))
        started = time.monotonic()
        draws = sensor_draws.run_all()
        section = sensor_draws.section(draws, time.monotonic() - started)
        quality.write_section(section, marker="sensor_draws")
        print("\n".join(section))
    else:
        for marker, found in kept.items():
            if found:
                quality.write_section(found.group(0).rstrip("\n").split("\n"), marker=marker)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
