"""Helpers for tests of whole runs (``antisway run``): a shipped scenario played for a
shorter time, a failure's diagnosis from the run's directory, and the check that a run
left no process behind."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import yaml

from antisway.daemon import RT_PRIORITY_ENV
from tests.helpers import ROOT
from tests.helpers.live import wait_until

SCENARIOS = ROOT / "config" / "scenarios"

#: The environment of a realtime run whose control quality a test judges: the sim and
#: the controller under SCHED_FIFO (antisway.daemon.RT_PRIORITY_ENV), as a rig runs them,
#: so that the run's own recorder and the machine's other work do not delay the loop
#: (where the machine refuses, the nodes say so and run normally). Without it, on this
#: 2-core machine with a benchmark beside it, the single move missed 1 run in 2 (loop
#: latency median 2.1 ms, p99 12-16 ms, at 200 Hz); with it 1.4 ms and 3.9 ms.
REALTIME_ENV = {RT_PRIORITY_ENV: "10"}


def shortened(name: str, duration_s: float, directory: Path) -> Path:
    """Shipped scenario ``name`` (its targets and pass criteria) with ``duration_s`` s of
    play, written into ``directory``; for realtime runs, whose play is wall time."""
    data = yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text(encoding="utf-8"))
    data["duration_s"] = duration_s
    path = directory / f"{name}_{duration_s:g}s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def processes_mentioning(marker: str) -> list[str]:
    """Command lines of the running processes (other than this one) that contain ``marker``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if marker in cmdline:
            found.append(f"{entry.name}: {cmdline}")
    return found


def diagnosis(run, out: Path) -> str:
    """The run's output, its nodes' logs and the metrics' events, for a failure message."""
    parts = [run.output()]
    for name in ("sim.log", "controller.log", "metrics.json"):
        if (out / name).exists():
            parts.append(f"--- {name}\n" + (out / name).read_text(encoding="utf-8")[-3000:])
    return "\n".join(parts)


def no_processes_left(marker: str) -> None:
    wait_until(lambda: not processes_mentioning(marker), 5.0, f"no process mentioning {marker}")


def kill_processes_mentioning(marker: str) -> None:
    """SIGKILL, by pid, every process whose command line contains ``marker`` (the nodes
    of a run whose runner was killed: in their own sessions, they outlive it)."""
    for line in processes_mentioning(marker):
        try:
            os.kill(int(line.split(":", 1)[0]), signal.SIGKILL)
        except ProcessLookupError:
            pass
    no_processes_left(marker)
