"""The controller node's cost per state, phase by phase: ``python -m bench.node_phases``
(also in ``make bench``).

The node's control path for one ``state`` is: decode the payload, the control loop's
bookkeeping around the step (timed targets, the command's plan ahead and its message),
the step itself (the Kalman filter's update, the delay's measurement, the length's
sample gathering, then the MPC's maps and the plan's gather), encode the ``cmd`` and put
it on a real Zenoh publisher (a subscriber in a second session on the loopback, so that
the put has a route); after it, off the state's path, the loop's telemetry items (the
reference sample, the estimate and the plan's inputs: ``ControlLoop.answer`` defers
them), the telemetry (built and put by the telemetry thread) and the garbage
collection the node runs at that safe point (antisway/daemon.py: the collector's due
generation collected there, not wherever an allocation crosses its count). Here every phase runs
in one thread of one process, timed with the thread's CPU clock, on the default
configuration (the inverted pole at 200 Hz, its pivot encoder) and the crane's (the
camera's late samples), in a loop that sends a new target every 2 s: what the node pays
before any GIL hand-off or scheduling delay, which the loop-latency table
(bench/latency.py) measures between processes.
"""

from __future__ import annotations

import argparse
import collections
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from antisway.bus import declare_publisher, free_port, keys, open_session
from antisway.config import BusSettings, load_config
from antisway.control_loop import ControlLoop, telemetry_message
from antisway.daemon import collect_due
from antisway.messages import State, Target, decode, encode, sample_message
from sim import Simulator

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = (
    ("inverted, pivot encoder", "config/default.yaml"),
    ("crane, camera", "config/hanging.yaml"),
)
#: A new target this often, s (sim time), alternating between two.
RETARGET_S = 2.0
TARGETS = ((0.5, 0.2, 0.0), (0.0, 0.0, 0.0))
#: The phases, in the order the node runs them.
PHASES = (
    "decode",
    "estimator",
    "delay",
    "length samples",
    "step, the rest",
    "loop, around the step",
    "encode cmd",
    "put cmd",
    "telemetry items (after the put)",
    "telemetry (its thread)",
    "garbage collection (after the put)",
)
ON_PATH = PHASES[:8]
#: What the node adds to ``ctl.step`` on the state's path (issue 20: at most 100 µs).
NODE_OWN = ("decode", "loop, around the step", "encode cmd", "put cmd")


class _Clock:
    """Adds each wrapped call's thread CPU time to its phase's total for this state."""

    def __init__(self) -> None:
        self.now: dict[str, float] = collections.defaultdict(float)

    def wrap(self, owner, name: str, phase: str) -> None:
        call: Callable = getattr(owner, name)

        def timed(*args, **kwargs):
            t0 = time.thread_time()
            try:
                return call(*args, **kwargs)
            finally:
                self.now[phase] += time.thread_time() - t0

        setattr(owner, name, timed)


def _sessions(rig: str):
    """A publishing and a subscribing Zenoh session on the loopback (the subscriber
    takes every topic of ``rig``, so that each put has a route); returns the publishing
    session and the closer of both."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusSettings(rig=rig, listen=(endpoint,), connect=(endpoint,))
    publishing = open_session(bus, listen=True)
    subscribing = open_session(bus, listen=False)
    subscribing.declare_subscriber(f"antisway/{rig}/**", lambda _sample: None)

    def close() -> None:
        subscribing.close()
        publishing.close()

    return publishing, close


def run(path: str, states: int) -> dict[str, np.ndarray]:
    """Per phase, its cost for each of ``states`` states (µs), after a 1 s warm-up, on
    the config at ``path``."""
    cfg = load_config(ROOT / path)
    sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
    loop = ControlLoop(cfg)
    ctl = loop.ctl
    clock = _Clock()
    clock.wrap(ctl, "step", "step")
    clock.wrap(ctl.estimator, "update", "estimator")
    clock.wrap(ctl._delay, "update", "delay")
    if ctl._length is not None:
        clock.wrap(ctl._length, "update", "length samples")
    rig = f"phases{os.getpid()}"
    session, close = _sessions(rig)
    k = keys(rig)
    pubs = {
        name: declare_publisher(session, k.topic(name), name)
        for name in ("cmd", "reference", "estimate", "plan", "status", "events")
    }
    dt = cfg.controller.dt
    warm, every = round(1.0 / dt), round(RETARGET_S / dt)
    out: dict[str, list[float]] = {phase: [] for phase in PHASES}
    seqs: collections.Counter = collections.Counter()
    try:
        for i in range(warm + states):
            if i % every == 0:
                target = TARGETS[(i // every) % 2]
                loop.target(Target(seq=i, t=sim.t, position=list(target)))
            samples = [sample_message(s) for s in sim.measure()]
            payload = encode(State(seq=i, t=sim.t, samples=samples))
            clock.now.clear()
            t0 = time.thread_time()
            state = decode(State, payload)
            t1 = time.thread_time()
            cmd, telemetry = loop.answer(state, 0.0)
            t2 = time.thread_time()
            wire = encode(cmd)
            t3 = time.thread_time()
            pubs["cmd"].put(wire)
            t4 = time.thread_time()
            items = telemetry()
            t5 = time.thread_time()
            for item in items:
                topic = {"event": "events"}.get(item[0], item[0])
                message = telemetry_message(item, seqs[topic], sim.t, cfg)
                seqs[topic] += 1
                pubs[topic].put(encode(message))
            t6 = time.thread_time()
            collect_due()  # the node's safe point (antisway/daemon.py)
            t7 = time.thread_time()
            sim.step(cmd.u)
            if i < warm:
                continue
            now = clock.now
            inner = now["estimator"] + now["delay"] + now["length samples"]
            for phase, seconds in zip(
                PHASES,
                (
                    t1 - t0,
                    now["estimator"],
                    now["delay"],
                    now["length samples"],
                    now["step"] - inner,
                    (t2 - t1) - now["step"],
                    t3 - t2,
                    t4 - t3,
                    t5 - t4,
                    t6 - t5,
                    t7 - t6,
                ),
                strict=True,
            ):
                out[phase].append(seconds * 1e6)
    finally:
        close()
    return {phase: np.array(v) for phase, v in out.items()}


def table(states: int = 2000) -> list[str]:
    """The breakdown's markdown table (both configurations), with per configuration the
    state's path's sum and the node's own part of it (all but the step), per state."""
    lines = [
        f"**The node's control path, phase by phase** (`bench/node_phases.py`: {states} "
        "states per configuration, one thread, thread CPU time, a new target every 2 s; "
        "median / p99 µs):",
        "",
        "| phase | " + " | ".join(name for name, _ in CONFIGS) + " |",
        "|---|" + "---:|" * len(CONFIGS),
    ]
    results = [run(path, states) for _, path in CONFIGS]
    for phase in PHASES:
        cells = [f"{np.median(r[phase]):.0f} / {np.percentile(r[phase], 99):.0f}" for r in results]
        lines.append(f"| {phase} | " + " | ".join(cells) + " |")
    for label, phases in (
        ("state to put, sum", ON_PATH),
        ("the node's own (decode, loop, encode, put), sum", NODE_OWN),
    ):
        sums = []
        for r in results:
            total = sum(r[phase] for phase in phases)
            sums.append(f"**{np.median(total):.0f} / {np.percentile(total, 99):.0f}**")
        lines.append(f"| {label} | " + " | ".join(sums) + " |")
    return lines


def retarget_costs(path: str, moves: int = 20) -> dict[str, np.ndarray]:
    """A new target's cost (µs of thread CPU time, per move) on the config at ``path``:
    on the control thread when the move is planned there (``ControlLoop.target``, as in
    lockstep; the next step then fills the plan's first window), and with the realtime
    node's planner thread (the control thread prepares the move and later adopts it,
    filling the first window then, between two states; the planner thread plans it). A
    move every 0.5 s, mid-move of the last one."""
    cfg = load_config(ROOT / path)
    dt = cfg.controller.dt
    every = round(0.5 / dt)
    out: dict[str, list[float]] = {"inline": [], "prepare + adopt": [], "planner thread": []}
    for off_path in (False, True):
        sim = Simulator(cfg.truth, cfg.sim, cfg.controller.dt, cfg.sim_sensors)
        loop = ControlLoop(cfg)
        loop.plan_off_path = off_path
        for i in range(every * (moves + 1)):
            state = State(seq=i, t=sim.t, samples=[sample_message(s) for s in sim.measure()])
            cmd, _ = loop.state(state, 0.0)
            sim.step(cmd.u)
            if i % every or i == 0:
                continue
            target = Target(seq=i, t=0.0, position=list(TARGETS[(i // every) % 2]))
            t0 = time.thread_time()
            loop.target(target)
            t1 = time.thread_time()
            if not off_path:
                out["inline"].append((t1 - t0) * 1e6)
                continue
            [(_, move, timed)] = loop.to_plan
            loop.to_plan.clear()
            move.plan()
            t2 = time.thread_time()
            loop.planned(target, move, timed)
            t3 = time.thread_time()
            out["prepare + adopt"].append((t1 - t0 + t3 - t2) * 1e6)
            out["planner thread"].append((t2 - t1) * 1e6)
    return {name: np.array(v) for name, v in out.items()}


def retarget_table(moves: int = 20) -> list[str]:
    """The retarget's costs as a markdown table (both configurations)."""
    lines = [
        f"**A new target's cost** (`bench/node_phases.py`: {moves} moves per configuration, "
        "each mid-move of the last; thread CPU time, median / max µs):",
        "",
        "| where | " + " | ".join(name for name, _ in CONFIGS) + " |",
        "|---|" + "---:|" * len(CONFIGS),
    ]
    results = [retarget_costs(path, moves) for _, path in CONFIGS]
    rows = (
        ("planned on the control thread (lockstep)", "inline"),
        ("realtime: the control thread (prepare; adopt, with the first window)", "prepare + adopt"),
        ("realtime: the planner thread", "planner thread"),
    )
    for label, key in rows:
        cells = [f"{np.median(r[key]):.0f} / {r[key].max():.0f}" for r in results]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=2000, help="timed states per config")
    args = parser.parse_args(argv)
    print("\n".join([*table(args.states), "", *retarget_table()]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
