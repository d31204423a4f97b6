"""Loop latency at 200, 500 and 1000 Hz: the realtime single move beside a bare ping-pong floor.

``python -m bench.latency [--duration S] [--rates 200 500 1000] [--variants ...]`` (also
from ``python -m bench.run``, which appends the table to bench/results.md).

- **floor**: two bare Python processes with the bus's Zenoh settings (peer sessions,
  explicit endpoints, express, real-time priority, blocking congestion control): the
  pinger (like the sim: it listens, publishes a ``state``-sized JSON on an absolute
  schedule at the rate) and the answerer (like the controller: it connects, parses the
  JSON, does 60 µs of busy work and puts a ``cmd``-sized JSON). Latency: the pinger's
  put → the answer's arrival, in the pinger. Variants of the answerer: ``callback``
  (answers in Zenoh's callback), ``thread`` (the callback hands the sample to its own
  thread), ``channel`` (no Python callback: Zenoh's ring channel of one, read by a
  thread blocked in ``recv``), ``spin`` (a thread busy-polls a FIFO channel: the
  path stays hot, a core burns); ``+fifo``: both processes under SCHED_FIFO.
- **node**: ``antisway run --realtime`` on the single move (``config/scenarios/
  single_move.yaml``, its duration stretched to ``--duration``) with controller.dt =
  1/rate, controller.horizon = :data:`HORIZON_S` · rate and
  controller.limits.soft_stride = :data:`SOFT_SPACING_S` · rate: loop latency (the
  sim's put of a state → its receipt of the command answering it, measured in the sim
  as the pinger measures the floor: ``metrics.json``'s ``loop_latency_us``), deadline
  misses (latency > dt), the controller's skipped states, passed.
  ``+fifo``: the nodes under SCHED_FIFO (:data:`antisway.daemon.RT_PRIORITY_ENV`);
  ``+spin``: the controller with ``bus.receive: spin`` (its control thread polls);
  ``+spin+fifo``: both.

Each node row's ratio divides by the same run's naive floor (``callback``) at that rate.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from antisway.metrics import spread

ROOT = Path(__file__).resolve().parent.parent
RATES = (200, 500, 1000)
FLOOR_VARIANTS = ("callback", "thread", "channel", "spin", "callback+fifo", "thread+fifo")
NODE_VARIANTS = ("node", "node+spin", "node+fifo", "node+spin+fifo")
#: What ``make bench`` measures at each rate: the naive floor and the node both ways.
DEFAULT_VARIANTS = ("callback", "spin", "node", "node+spin", "node+fifo", "node+spin+fifo")
#: The answerer's dummy work per answer, s (about a controller step).
WORK_S = 60e-6
#: The MPC's horizon, s, at every rate: config/default.yaml's 40 stages of 5 ms. With
#: 40 stages at 1 ms (0.04 s) the single move fails even in lockstep (16.2° of sway).
HORIZON_S = 0.2
#: The soft constraints' spacing, s, at every rate: config/default.yaml's every 4th of
#: 5 ms stages (at 1 kHz every 20th), so the QP has as many rows at every rate.
SOFT_SPACING_S = 0.02
#: SCHED_FIFO priority of the "+fifo" variants (1..99; moderate, below the kernel's own).
FIFO_PRIORITY = 10


def _fifo(enabled: bool) -> None:
    if enabled:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))


def _payloads() -> tuple[bytes, bytes]:
    from antisway.messages import Command, State, encode

    state = encode(State.perfect(seq=123456, t=123.456789, x=[0.1234567891234] * 10))
    cmd = encode(
        Command(
            seq=123456,
            t=123.456789,
            u=[1.23456789, -2.3456789, 21.582],
            law="mpc",
            solve_time_us=31.5,
            iterations=12,
            source="0123456789abcdef0123456789abcdef",
        )
    )
    return state, cmd


def answerer(endpoint: str, rig: str, variant: str) -> None:
    """The answering process: parse, 60 µs of work, answer; until stdin closes."""
    import zenoh

    from antisway.bus import declare_publisher, keys, open_session
    from antisway.config import BusSettings

    _fifo(variant.endswith("+fifo"))
    mode = variant.removesuffix("+fifo")
    bus = BusSettings(rig=rig, listen=(endpoint,), connect=(endpoint,))
    session = open_session(bus, listen=False)
    k = keys(rig)
    pub = declare_publisher(session, k.cmd, "cmd")
    _, answer = _payloads()

    def work(payload: bytes) -> None:
        seq = json.loads(payload)["seq"]
        until = time.perf_counter() + WORK_S
        while time.perf_counter() < until:
            pass
        pub.put(answer.replace(b'"seq":123456', b'"seq":%d' % seq))

    stop = threading.Event()
    if mode == "callback":
        session.declare_subscriber(k.state, lambda s: work(s.payload.to_bytes()))
    elif mode == "thread":
        slot: list = []
        wake = threading.Event()

        def hand_over(sample) -> None:
            slot.append(sample.payload.to_bytes())
            wake.set()

        def run() -> None:
            while not stop.is_set():
                wake.wait(0.1)
                wake.clear()
                while slot:
                    work(slot.pop())
                    slot.clear()

        session.declare_subscriber(k.state, hand_over)
        threading.Thread(target=run, daemon=True).start()
    elif mode == "channel":
        ring = session.declare_subscriber(k.state, zenoh.handlers.RingChannel(1))

        def receive() -> None:
            while not stop.is_set():
                try:
                    sample = ring.recv()
                except zenoh.ZError:
                    return  # undeclared
                work(sample.payload.to_bytes())

        threading.Thread(target=receive, daemon=True).start()
    else:  # spin
        sub = session.declare_subscriber(k.state, zenoh.handlers.FifoChannel(64))

        def spin() -> None:
            while not stop.is_set():
                sample = sub.try_recv()
                if sample is not None:
                    work(sample.payload.to_bytes())

        threading.Thread(target=spin, daemon=True).start()
    print("ready", flush=True)
    sys.stdin.read()
    stop.set()
    session.close()


def floor(rate: float, duration: float, variant: str) -> dict:
    """The ping-pong floor at ``rate`` Hz for ``duration`` s; latencies in µs."""
    from antisway.bus import declare_publisher, free_port, keys, open_session
    from antisway.config import BusSettings

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rig = f"floor{os.getpid()}"
    fifo = variant.endswith("+fifo")
    child = subprocess.Popen(
        [sys.executable, "-m", "bench.latency", "--answerer", endpoint, rig, variant],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    session = None
    policy = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        _fifo(fifo)
        bus = BusSettings(rig=rig, listen=(endpoint,), connect=(endpoint,))
        session = open_session(bus, listen=True)
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("the answering process did not start")
        k = keys(rig)
        arrived: list[tuple[int, int]] = []

        def on_answer(sample) -> None:
            at = time.perf_counter_ns()
            arrived.append((json.loads(sample.payload.to_bytes())["seq"], at))

        session.declare_subscriber(k.cmd, on_answer)
        pub = declare_publisher(session, k.state, "state")
        payload, _ = _payloads()
        deadline = time.monotonic() + 10.0
        while not arrived:  # until the route is up
            if time.monotonic() > deadline:
                raise RuntimeError("no answer within 10 s")
            pub.put(payload)
            time.sleep(0.05)
        time.sleep(0.2)
        arrived.clear()
        period_ns = round(1e9 / rate)
        n = int(duration * rate)
        sent = np.zeros(n, dtype=np.int64)
        start = time.perf_counter_ns() + period_ns
        for i in range(n):
            due = start + i * period_ns
            wait = (due - time.perf_counter_ns()) / 1e9
            if wait > 0:
                time.sleep(wait)
            msg = payload.replace(b'"seq":123456', b'"seq":%d' % i)
            sent[i] = time.perf_counter_ns()
            pub.put(msg)
        time.sleep(0.2)
    finally:
        if session is not None:
            session.close()
        os.sched_setscheduler(0, *policy)
        child.stdin.close()
        try:
            child.wait(5)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
    got = {i: at for i, at in arrived if 0 <= i < n}
    latency = np.array([(got[i] - sent[i]) / 1e3 for i in sorted(got)])
    return {
        **spread(latency)._asdict(),
        "misses": int((latency > 1e6 / rate).sum()) + (n - len(latency)),
        "steps": n,
    }


def node(rate: float, duration: float, fifo: bool, spin: bool = False) -> dict:
    """``antisway run --realtime`` on the single move at controller.dt = 1/rate
    (``spin``: with bus.receive = spin)."""
    from antisway.bus import free_port
    from antisway.recording import read_recording

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    scenario = yaml.safe_load((ROOT / "config/scenarios/single_move.yaml").read_text())
    scenario["duration_s"] = max(duration, scenario["duration_s"])
    env = dict(os.environ)
    if fifo:
        from antisway.daemon import RT_PRIORITY_ENV

        env[RT_PRIORITY_ENV] = str(FIFO_PRIORITY)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "single_move.yaml"
        path.write_text(yaml.safe_dump(scenario), encoding="utf-8")
        out = Path(tmp) / "run"
        proc = subprocess.run(
            [
                str(Path(sys.executable).with_name("antisway")),
                "run",
                "--config",
                str(ROOT / "config/default.yaml"),
                "--scenario",
                str(path),
                "--realtime",
                *(arg for o in _rate_overrides(rate) for arg in ("--set", o)),
                "--set",  # a rig and a port of its own, away from any demo on the machine
                f"bus.rig=latency{os.getpid()}",
                "--set",
                f"bus.listen=[{endpoint}]",
                "--set",
                f"bus.connect=[{endpoint}]",
                "--set",
                f"bus.receive={'spin' if spin else 'callback'}",
                "--out",
                str(out),
            ],
            capture_output=True,
            text=True,
            env=env,
            cwd=ROOT,
            timeout=duration + 120,
        )
        metrics_path = out / "metrics.json"
        if not metrics_path.exists():
            raise RuntimeError(f"antisway run failed ({proc.returncode}): {proc.stderr[-800:]}")
        metrics = json.loads(metrics_path.read_text())
        rec = read_recording(out / "recording.mcap")
        statuses = [m for _, m in rec.messages.get("status", []) if m.node == "controller"]
        sims = [m for _, m in rec.messages.get("status", []) if m.node == "sim"]
    lat = metrics["loop_latency_us"]
    jitter = [s.jitter_us.p99 for s in sims if s.jitter_us is not None]
    return {
        "median": lat["median"],
        "p99": lat["p99"],
        "max": lat["max"],
        "misses": metrics["deadline_misses"],
        "steps": metrics["steps"],
        "skipped": statuses[-1].skipped_states if statuses else None,
        "passed": metrics["passed"],
        "failed": metrics.get("failed", []),
        "max_sway_deg": metrics["max_sway_deg"],
        "sim_jitter_p99": max(jitter) if jitter else None,
        "latency_source": metrics["loop_latency_source"],
    }


def table(duration: float, rates=RATES, variants=DEFAULT_VARIANTS) -> list[str]:
    """Measure every variant at every rate, interleaved per rate; the markdown table."""
    lines = [
        f"## Loop latency, realtime, {duration:g} s per row",
        "",
        "| rate | what | median µs | p99 µs | max µs | misses | skipped | passed | "
        "median / p99 vs floor | notes |",
        "|---:|---|---:|---:|---:|---:|---:|---|---:|---|",
    ]
    for rate in rates:
        base = None
        for variant in variants:
            try:
                if variant.startswith("node"):
                    r = node(rate, duration, variant.endswith("+fifo"), "+spin" in variant)
                else:
                    r = floor(rate, duration, variant)
            except Exception as exc:  # one failed row must not lose the table
                lines.append(f"| {rate} | {variant} | | | | | | | | failed: {exc} |")
                continue
            if variant == "callback":
                base = r
            ratio = (
                f"{r['median'] / base['median']:.2f} / {r['p99'] / base['p99']:.2f}"
                if base and variant != "callback"
                else ""
            )
            if variant.startswith("node"):
                what = f"**{variant}**: antisway run --realtime, single move"
                notes = (
                    f"{r['steps']} steps, max sway {r['max_sway_deg']:.2f}°, sim jitter p99 "
                    f"{r['sim_jitter_p99'] or 0:.0f} µs, latency measured in the "
                    f"{r['latency_source']}"
                    + (f"; failed {', '.join(r['failed'])}" if r["failed"] else "")
                )
                skipped, passed = r["skipped"], "yes" if r["passed"] else "**no**"
            else:
                what = f"floor: ping-pong, {variant}"
                notes, skipped, passed = f"{r['steps']} round trips", "", ""
            lines.append(
                f"| {rate} | {what} | {r['median']:.0f} | {r['p99']:.0f} | {r['max']:.0f} | "
                f"{r['misses']} | {skipped} | {passed} | {ratio} | {notes} |"
            )
            print(lines[-1], file=sys.stderr, flush=True)
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per row")
    parser.add_argument("--rates", type=float, nargs="+", default=list(RATES))
    parser.add_argument(
        "--variants",
        nargs="+",
        default=list(DEFAULT_VARIANTS),
        choices=FLOOR_VARIANTS + NODE_VARIANTS,
        metavar="V",
        help=f"of {', '.join(FLOOR_VARIANTS + NODE_VARIANTS)}",
    )
    parser.add_argument(
        "--profile", action="store_true", help="time each stage of the hot path in-process"
    )
    parser.add_argument("--answerer", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.answerer:
        answerer(*args.answerer)
        return 0
    if args.profile:
        print("\n".join(profile()))
        return 0
    print("\n".join(table(args.duration, [int(r) for r in args.rates], args.variants)))
    return 0


# -- the hot path, stage by stage (in-process) -------------------------------------------
def _timed(fn, n: int, idle_s: float) -> np.ndarray:
    """Times of ``fn()`` over ``n`` calls, µs, each after ``idle_s`` of sleep (0 = hot)."""
    out = np.empty(n)
    for i in range(n):
        if idle_s:
            time.sleep(idle_s)
        t0 = time.perf_counter_ns()
        fn()
        out[i] = (time.perf_counter_ns() - t0) / 1e3
    return out


def _handoff(n: int, idle_s: float, busy: bool) -> np.ndarray:
    """Event.set in one thread → the waiting thread runs, µs; ``busy``: a third thread
    builds ``plan`` messages meanwhile (the telemetry thread's GIL use)."""
    from antisway.config import load_config
    from antisway.control_loop import telemetry_message

    cfg = load_config(None)
    states = np.zeros((41, 10))
    plan = ("plan", 0.0, 0.005, lambda: states)
    wake, done, stop = threading.Event(), threading.Event(), threading.Event()
    stamp = [0]
    out = np.empty(n)

    def waiter() -> None:
        for i in range(n):
            wake.wait()
            out[i] = (time.perf_counter_ns() - stamp[0]) / 1e3
            wake.clear()
            done.set()

    def telemetry() -> None:
        while not stop.is_set():
            telemetry_message(plan, 0, 0.0, cfg).model_dump_json()

    threads = [threading.Thread(target=waiter)]
    if busy:
        threads.append(threading.Thread(target=telemetry, daemon=True))
    for t in threads:
        t.start()
    for _ in range(n):
        time.sleep(idle_s)
        done.clear()
        stamp[0] = time.perf_counter_ns()
        wake.set()
        done.wait()
    stop.set()
    threads[0].join()
    return out


def profile(n: int = 2000) -> list[str]:
    """Each stage of the node's hot path, hot (back to back) and after a 1 ms idle; the
    controller's at 200 Hz (config/default.yaml) and at 1 kHz (the latency rows' settings),
    on the states of the single move's closed loop."""
    import zenoh

    from antisway.config import load_config
    from antisway.messages import Command, State, decode, encode

    sys.setswitchinterval(2e-4)  # as the node
    state_payload, cmd_payload = _payloads()
    cmd = decode(Command, cmd_payload)
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    from antisway.bus import declare_publisher

    pub = declare_publisher(session, "bench/profile/cmd", "cmd")
    session.declare_subscriber("bench/profile/cmd", lambda s: None)
    payload = encode(cmd)
    cfg200 = load_config(ROOT / "config/default.yaml")
    cfg1k = load_config(ROOT / "config/default.yaml", _rate_overrides(1000))
    stages = [
        ("decode the state (pydantic, strict JSON)", lambda: lambda: decode(State, state_payload)),
        (
            "ControlLoop.state at 200 Hz: step + telemetry decisions + Command",
            lambda: _replay(cfg200),
        ),
        ("ControlLoop.state at 1 kHz (horizon 200)", lambda: _replay(cfg1k)),
        ("encode the cmd", lambda: lambda: encode(cmd)),
        ("put on the express cmd publisher (local subscriber)", lambda: lambda: pub.put(payload)),
        ("uncontended threading.Lock acquire + release", _lock_cycle),
    ]
    lines = [
        "| stage | hot median µs | hot p99 µs | after 1 ms idle median µs | idle p99 µs |",
        "|---|---:|---:|---:|---:|",
    ]
    try:
        for what, make in stages:
            hot, idle = _timed(make(), n, 0.0), _timed(make(), n // 4, 1e-3)
            lines.append(_row(what, hot, idle))
        for busy in (False, True):
            hot, idle = _handoff(n // 4, 1e-4, busy), _handoff(n // 4, 1e-3, busy)
            what = "thread hand-off (Event.set → waiter runs)" + (
                ", telemetry thread busy building plans" if busy else ""
            )
            lines.append(_row(what + " (hot = 0.1 ms idle)", hot, idle))
    finally:
        session.close()
    return lines


def _rate_overrides(rate: float) -> list[str]:
    """The controller's settings of the latency rows at ``rate`` Hz (see the module doc)."""
    return [
        f"controller.dt={1.0 / rate}",
        f"controller.horizon={round(HORIZON_S * rate)}",
        f"controller.limits.soft_stride={max(1, round(SOFT_SPACING_S * rate))}",
    ]


def _replay(cfg):
    """A function that answers, one call each, the states of the single move's closed
    loop (0.5 m, 3 s; again from the start when they run out) with a ControlLoop."""
    from antisway.closed_loop import run_loop
    from antisway.control_loop import ControlLoop
    from antisway.messages import State, Target

    trace = run_loop(cfg, (0.5, 0.0, 0.0), 3.0)
    states = [
        State.perfect(seq=k, t=float(t), x=x.tolist())
        for k, (t, x) in enumerate(zip(trace.t, trace.x, strict=True))
    ]
    box: dict = {}

    def restart() -> None:
        box["loop"] = ControlLoop(cfg, source="0123456789abcdef0123456789abcdef")
        box["loop"].target(Target(seq=0, t=0.0, position=[0.5, 0.0, 0.0]))
        box["k"] = 0

    def answer() -> None:
        if box["k"] == len(states):
            restart()
        state = states[box["k"]]
        box["k"] += 1
        box["loop"].state(state, state.t)

    restart()
    return answer


def _lock_cycle():
    lock = threading.Lock()

    def cycle() -> None:
        with lock:
            pass

    return cycle


def _row(what: str, hot: np.ndarray, idle: np.ndarray) -> str:
    (hot_median, hot_p99, _), (idle_median, idle_p99, _) = spread(hot), spread(idle)
    return f"| {what} | {hot_median:.1f} | {hot_p99:.1f} | {idle_median:.1f} | {idle_p99:.1f} |"


if __name__ == "__main__":
    raise SystemExit(main())
