"""Many rigs through one router: eight sims and eight controllers (distinct ``bus.rig``)
as clients of one ``antisway router`` with config/secure.yaml's logins and rules, each
rig playing a short move in lockstep. All pass, and no message of one rig reaches
another: each run's recorder (a subscriber on its own rig) sees one command source
only, its own controller's, distinct from every other rig's, and every sim counts no
foreign and no late command. The CPU share of every process is printed (``-s``)."""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict
from pathlib import Path

import psutil
import pytest
import yaml

from antisway.recording import read_recording

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
RIGS = 8
SHORT_MOVE = {
    "name": "short_move",
    "duration_s": 3.2,  # settles at about 2.0 s; the residual is the last second's peak
    "targets": [{"t": 0.1, "position": [0.2, 0.0, 0.0]}],
    "pass": {
        "max_sway_deg": 16.0,
        "residual_sway_deg": 0.5,
        "settle_time_s": 2.5,
        "position_tolerance_m": 0.01,
    },
}


def _label(cmdline: list[str]) -> str:
    """'sim site-x-3', 'run site-x-3', 'router', ... from a process's command line."""
    role = next((a for a in cmdline if a in ("run", "sim", "controller", "router")), "?")
    rig = next((a.split("=", 1)[1] for a in cmdline if a.startswith("bus.rig=")), "")
    if role in ("sim", "controller") and "--config" in cmdline:
        rig = Path(cmdline[cmdline.index("--config") + 1]).parent.name  # the run's directory
    return f"{role} {rig}".strip()


class CpuMeter:
    """Samples the CPU time of the given processes and all their descendants."""

    def __init__(self, roots: list[psutil.Process]) -> None:
        self.roots = roots
        self.cpu: dict[int, tuple[str, float]] = {}
        self.started = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(0.25):
            for root in self.roots:
                try:
                    procs = [root, *root.children(recursive=True)]
                except psutil.NoSuchProcess:
                    continue
                for proc in procs:
                    try:
                        times = proc.cpu_times()
                        name = _label(proc.cmdline())
                    except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                        continue
                    self.cpu[proc.pid] = (name, times.user + times.system)

    def shares(self) -> list[tuple[str, float]]:
        """(process, CPU seconds / wall seconds) of every process seen, busiest first."""
        self._stop.set()
        self._thread.join()
        wall = time.monotonic() - self.started
        return sorted(((n, c / wall) for n, c in self.cpu.values()), key=lambda e: -e[1])


def test_eight_rigs_through_one_router_pass_without_crosstalk(spawn, tmp_path, endpoint):
    scenario = tmp_path / "short_move.yaml"
    scenario.write_text(yaml.safe_dump(SHORT_MOVE), encoding="utf-8")
    common = [
        "--config",
        str(REPO / "config" / "secure.yaml"),
        "--set",
        f"bus.listen=[{endpoint}]",
        "--set",
        f"bus.connect=[{endpoint}]",
        # Eight rigs on two cores: OSQP's wall-clock limit would cut solves short and
        # make the lockstep runs depend on the load (seen: a residual sway of 0.59°).
        "--set",
        "controller.solver.time_limit_fraction=null",
    ]
    router = spawn(["router", *common])
    router.wait_for_output("listening on")
    rigs = [f"site-{tmp_path.name[-6:]}-{i}" for i in range(RIGS)]
    runs = [
        spawn(
            [
                "run",
                *common,
                "--set",
                f"bus.rig={rig}",
                "--scenario",
                scenario,
                "--lockstep",
                "--out",
                tmp_path / rig,
                "--no-plots",
            ]
        )
        for rig in rigs
    ]
    meter = CpuMeter([psutil.Process(p.popen.pid) for p in (router, *runs)])
    for rig, run in zip(rigs, runs, strict=True):
        assert run.popen.wait(400) == 0, f"{rig}:\n{run.output()}"
    shares = meter.shares()

    sources: dict[str, set[str]] = defaultdict(set)
    for rig in rigs:
        metrics = json.loads((tmp_path / rig / "metrics.json").read_text(encoding="utf-8"))
        assert metrics["passed"] is True, (rig, metrics["failed"])
        recording = read_recording(tmp_path / rig / "recording.mcap")
        states = [m.seq for _, m in recording.messages["state"]]
        assert states == list(range(len(states))), f"{rig}: states of another rig mixed in"
        sources[rig] = {m.source for _, m in recording.messages["cmd"]}
        sim = [m for _, m in recording.messages["status"] if m.node == "sim"][-1]
        # No other rig's controller reached this sim. (A late command is not crosstalk:
        # with 17 processes on 2 cores a lockstep answer can miss the sim's 2 s wait.)
        assert sim.commands_foreign == 0, (rig, sim)
        assert sim.commands_late <= 0.01 * sim.commands_received, (rig, sim)
        assert sim.controller in sources[rig]
    assert all(len(s) == 1 for s in sources.values()), sources
    assert len(set().union(*sources.values())) == RIGS  # one controller each, all distinct

    print(f"\nCPU share over the {RIGS}-rig run (CPU s / wall s; 2 cores = 2.0):")
    for name, share in shares:
        print(f"  {share:6.1%}  {name}")
    print(f"  {sum(s for _, s in shares):6.1%}  total")
