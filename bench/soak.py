"""``make soak``: the rig in realtime for a long time, pushed and retargeted, watched for leaks.

The sim and the controller run as their own processes (``antisway sim`` and
``antisway controller``, realtime, a free port, a fresh rig). From this process a
retarget goes out every :data:`RETARGET_S` s (cycling through :data:`TARGETS`), and the
sim pushes the sphere every :data:`PUSH_S` s of sim time (``sim.impulses``). Every
:data:`SAMPLE_S` s the resident set size (RSS) of both nodes is sampled (psutil).

Reported at the end: the RSS growth of each node after the warm-up (pass: at most
:data:`MAX_GROWTH_MB`), the controller's deadline misses, the loop latency (a state's
arrival here → its command's arrival here) median/p99/p99.9/max, the step-time
percentiles from the controller's status, late and foreign commands, and faults.

    python -m bench.soak                       # 10 minutes (make soak)
    python -m bench.soak --duration-s 60 --warmup-s 20   # a one-minute try
    python -m bench.soak --config config/default.yaml    # another rig (default: the crane)

The default rig is the crane (config/hanging.yaml): its safe action is safe, so a stall
of the loaded machine costs a ``command_timeout``, not the run. The inverted demo rig
falls when commands stall for 0.1 s (measured: it fell within 5 s of the start in both
tries at a load of 5 on 2 cores), after which the plant is frozen and the soak stops.

Exit code 0 if every node's growth is within the bound and nothing faulted, else 1.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import yaml

from antisway import bus
from antisway.config import deep_merge, load_config
from antisway.messages import Command, ControllerStatus, SimStatus, State, Target, decode, encode
from antisway.metrics import spread

REPO = Path(__file__).resolve().parents[1]
RETARGET_S = 3.0
PUSH_S = 5.0
SAMPLE_S = 5.0
MAX_GROWTH_MB = 5.0
#: Where the retargets go, m (inside the default workspace), in turn.
TARGETS = ([0.4, 0.0, 0.0], [-0.3, 0.3, 0.1], [0.0, -0.4, 0.0], [0.2, 0.2, -0.1], [0, 0, 0])
#: The pushes on the sphere, N·s, in turn (0.03 N·s on 0.2 kg: 0.15 m/s).
PUSHES = ([0.03, 0.0, 0.0], [0.0, -0.03, 0.0], [-0.02, 0.02, 0.0])


class Watch:
    """The tool session's view: state and command arrival times, the last statuses."""

    def __init__(self, session, keys) -> None:
        self.lock = threading.Lock()
        self.state_at: dict[int, float] = {}
        self.latency_us: list[float] = []
        self.sim: SimStatus | None = None
        self.controller: list[ControllerStatus] = []

        def on_state(sample) -> None:
            msg = decode(State, sample.payload.to_bytes())
            with self.lock:
                self.state_at[msg.seq] = time.perf_counter()

        def on_cmd(sample) -> None:
            now = time.perf_counter()
            msg = decode(Command, sample.payload.to_bytes())
            with self.lock:
                sent = self.state_at.pop(msg.seq, None)
                if sent is not None:
                    self.latency_us.append((now - sent) * 1e6)
                if len(self.state_at) > 1000:  # unanswered states: keep the map small
                    for seq in sorted(self.state_at)[:-100]:
                        del self.state_at[seq]

        def on_status(sample) -> None:
            payload = sample.payload.to_bytes()
            with self.lock:
                if b'"node":"sim"' in payload:
                    self.sim = decode(SimStatus, payload)
                else:
                    self.controller.append(decode(ControllerStatus, payload))

        self.subs = [
            session.declare_subscriber(keys.state, on_state),
            session.declare_subscriber(keys.cmd, on_cmd),
            session.declare_subscriber(keys.status, on_status),
        ]


def _rss_mb(proc: psutil.Process) -> float:
    return proc.memory_info().rss / 2**20


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.soak", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--duration-s", type=float, default=600.0, help="wall time (default 600)")
    parser.add_argument("--warmup-s", type=float, default=60.0, help="RSS growth counts after this")
    parser.add_argument("--out", type=Path, help="write the result as JSON here")
    parser.add_argument(
        "--config", type=Path, default=REPO / "config" / "hanging.yaml", help="the rig's config"
    )
    args = parser.parse_args(argv)
    if not 0 < args.warmup_s < args.duration_s:
        parser.error("need 0 < --warmup-s < --duration-s")

    port, rig = bus.free_port(), f"soak-{os.getpid()}"
    endpoint = f"tcp/127.0.0.1:{port}"
    n_push = int(args.duration_s / PUSH_S) + 5
    impulses = [{"t": PUSH_S * (i + 1), "impulse": PUSHES[i % len(PUSHES)]} for i in range(n_push)]
    data = deep_merge(
        yaml.safe_load(args.config.read_text(encoding="utf-8")) or {},
        {
            "sim": {"mode": "realtime", "impulses": impulses},
            "bus": {"rig": rig, "listen": [endpoint], "connect": [endpoint]},
        },
    )
    folder = Path(tempfile.mkdtemp(prefix="antisway-soak-"))
    config = folder / "config.yaml"
    config.write_text(yaml.safe_dump(data), encoding="utf-8")
    cfg = load_config(config)
    keys = bus.keys(rig)
    antisway = str(Path(sys.executable).with_name("antisway"))
    procs: dict[str, subprocess.Popen] = {}
    session = None
    try:
        for name in ("sim", "controller"):
            log = (folder / f"{name}.log").open("wb")
            procs[name] = subprocess.Popen(
                [antisway, name, "--config", str(config)], stdout=log, stderr=subprocess.STDOUT
            )
        session = bus.open_session(cfg.bus, listen=False, role="operator")
        watch = Watch(session, keys)
        target_pub = bus.declare_publisher(session, keys.target, "target")
        give_up = time.monotonic() + 60
        while not watch.controller or watch.sim is None:
            if time.monotonic() > give_up or any(p.poll() is not None for p in procs.values()):
                raise RuntimeError(f"the nodes did not come up; logs in {folder}")
            time.sleep(0.1)
        nodes = {name: psutil.Process(p.pid) for name, p in procs.items()}
        print(
            f"soak: {args.duration_s:.0f} s realtime on rig {rig}, retarget every "
            f"{RETARGET_S:g} s, push every {PUSH_S:g} s; logs in {folder}",
            file=sys.stderr,
            flush=True,
        )
        started = time.monotonic()
        rss: dict[str, list[tuple[float, float]]] = {name: [] for name in nodes}
        next_target = next_sample = started
        k = 0
        while (now := time.monotonic()) < started + args.duration_s:
            if any(p.poll() is not None for p in procs.values()):
                raise RuntimeError(f"a node died; logs in {folder}")
            if watch.sim is not None and watch.sim.fault is not None:
                print(
                    f"soak: the plant faulted, stopping: {watch.sim.fault.reason}", file=sys.stderr
                )
                break
            if now >= next_target:
                target = Target(seq=k, t=0.0, position=tuple(TARGETS[k % len(TARGETS)]))
                target_pub.put(encode(target))
                k += 1
                next_target += RETARGET_S
            if now >= next_sample:
                for name, proc in nodes.items():
                    rss[name].append((now - started, _rss_mb(proc)))
                next_sample += SAMPLE_S
            time.sleep(0.05)
        for name, proc in nodes.items():
            rss[name].append((time.monotonic() - started, _rss_mb(proc)))
        with watch.lock:
            result = _summary(args, rss, watch)
    finally:
        if session is not None:
            session.close()
        for proc in procs.values():
            proc.send_signal(signal.SIGTERM)
        for proc in procs.values():
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    print(json.dumps(result, indent=2))
    if args.out:
        args.out.write_text(json.dumps(result, indent=2), encoding="utf-8")
    return 0 if result["passed"] else 1


def _summary(args, rss: dict, watch: Watch) -> dict:
    growth = {}
    for name, samples in rss.items():
        after = [mb for t, mb in samples if t >= args.warmup_s] or [samples[-1][1]]
        base = [mb for t, mb in samples if t <= args.warmup_s][-1]
        growth[name] = {
            "rss_at_warmup_mb": round(base, 2),
            "rss_end_mb": round(samples[-1][1], 2),
            "growth_after_warmup_mb": round(max(after) - base, 2),
        }
    lat = np.array(watch.latency_us)
    last = watch.controller[-1]
    p99s = [s.step_time_us.p99 for s in watch.controller if s.step_time_us]
    medians = [s.step_time_us.median for s in watch.controller if s.step_time_us]
    sim = watch.sim
    faults = {
        "sim": sim.fault and f"{sim.fault.kind} at t = {sim.fault.t:.2f} s",
        "controller": last.fault,
    }
    passed = all(g["growth_after_warmup_mb"] <= MAX_GROWTH_MB for g in growth.values())
    passed = passed and faults["sim"] is None and faults["controller"] is None
    return {
        "duration_s": args.duration_s,
        "warmup_s": args.warmup_s,
        "rss": growth,
        "max_growth_mb": MAX_GROWTH_MB,
        "steps": last.steps,
        "missed_deadlines": last.missed_deadlines,
        "loop_latency_us": {
            "n": int(lat.size),
            **{k: round(v, 1) for k, v in spread(lat)._asdict().items()},
            "p99.9": round(float(np.percentile(lat, 99.9)), 1),
        },
        "step_time_us": {
            "median_of_medians": round(float(np.median(medians)), 1),
            "worst_p99": round(float(max(p99s)), 1),
        },
        "sim": {
            "commands_received": sim.commands_received,
            "commands_late": sim.commands_late,
            "commands_foreign": sim.commands_foreign,
            "rate_hz": round(sim.rate_hz, 1),
        },
        "faults": faults,
        "passed": passed,
    }


if __name__ == "__main__":
    sys.exit(main())
