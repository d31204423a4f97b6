"""Helpers for tests of whole runs (``antisway run``): a shipped scenario played for a
shorter time, a failure's diagnosis from the run's directory, and the check that a run
left no process behind."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import yaml

from tests.helpers import ROOT
from tests.helpers.live import wait_until

SCENARIOS = ROOT / "config" / "scenarios"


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
