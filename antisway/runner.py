"""``antisway run``: the sim and the controller together through a scenario, recorded and scored.

1. Validate the scenario and build the effective config (:func:`antisway.scenario.effective_config`:
   the config, the scenario's config changes, disturbances and initial state, the pacing
   mode); a problem exits 2 before anything starts.
2. Write it to ``DIR/config.yaml`` and start ``antisway sim`` and ``antisway controller``
   with it (and ``antisway view --tune`` with ``--view``), each in its own process group, stderr
   to ``DIR/<node>.log``.
3. Open a Zenoh *client* session on the sim (the sim routes for its clients, so this
   session gets every message from the first one on), record ``antisway/<rig>/**`` into
   ``DIR/recording.mcap`` and wait for the nodes' liveliness tokens.
4. Play: publish every target at the scenario's start, each stamped with its sim time
   (the controller holds them and starts each move at the state that reaches it, so
   this process's own delays cannot shift a move); stop at ``duration_s`` or at a
   simulator fault. In lockstep the scenario clock is the sim's; in realtime the sim
   runs (holding the pendulum with its safe action) before
   the controller is up, so the scenario starts at ``t0``, the state the controller first
   answered, and scenarios with disturbances or an initial state need lockstep.
   Progress goes to stderr: on a terminal a bar (the scenario's elapsed sim time, sway,
   solve time, law) redrawn in place; otherwise (a log) one line per second.
5. Stop the nodes (SIGTERM to the group, SIGKILL after :data:`STOP_TIMEOUT_S`) — also on
   SIGINT/SIGTERM to the run or any error — then write ``metrics.json`` and the plots
   (:mod:`antisway.report`; none with ``--no-plots``) and print the summary and the
   run directory.

Exit codes: 0 every pass criterion holds, 1 one fails or the run could not complete,
2 bad config or scenario, 130 interrupted.

Why one module of about 400 lines: the steps above are one object's (:class:`Run`), and
they share its processes, session, recorder and clock; the scenario, the metrics, the
recording and the report it drives are their own modules.
"""

from __future__ import annotations

import dataclasses
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import zenoh
from pydantic import BaseModel, ConfigDict

from antisway import bus
from antisway.config import Config, ConfigError, dump_yaml
from antisway.messages import (
    ControllerStatus,
    MessageError,
    StateVector,
    Target,
    decode,
)
from antisway.recording import Recorder, read_recording
from antisway.report import write_report
from antisway.rig import rig_of
from antisway.run_metrics import summary
from antisway.scenario import Scenario, effective_config, load_scenario


class _Heard(BaseModel):
    """The fields of a rig's message this process acts on; the rest of the payload is
    skipped, not validated (it is recorded as it came, and the report decodes the
    recording): the run reads every ``state``, ``truth`` and ``cmd`` beside the loop,
    at a fifth of a full decode's cost."""

    model_config = ConfigDict(extra="ignore", frozen=True)

    seq: int
    t: float = 0.0
    fault: str | None = None


class _HeardTruth(_Heard):
    x: StateVector


class _HeardCommand(_Heard):
    law: str


def _heard(kind: type[_Heard], payload: bytes) -> _Heard:
    try:
        return kind.model_validate_json(payload)
    except ValueError as exc:  # pydantic's ValidationError is one
        raise MessageError(str(exc)) from None


#: How long a node may take to start (its liveliness token visible), s.
START_TIMEOUT_S = 60.0
#: No state for this long while playing is an error, s (wall clock).
STATE_TIMEOUT_S = 10.0
#: How long the end waits for the truth beside the last state, s.
FINAL_TRUTH_WAIT_S = 2.0
#: SIGTERM, then SIGKILL after this long, s.
STOP_TIMEOUT_S = 5.0
#: Progress lines in a log (stderr not a terminal): one per this many seconds, wall clock.
LOG_PROGRESS_PERIOD_S = 1.0


class RunError(Exception):
    """The run could not complete (a node did not start, died or went silent)."""


class _Interrupted(Exception):
    pass


def main(
    cfg: Config,
    config_path: Path | None,
    overrides: tuple[str, ...],
    scenario_path: Path,
    out_dir: Path | None,
    mode: str | None,
    view_port: int | None = None,
    plots: bool = True,
) -> int:
    """``antisway run``; returns the exit code (see the module docstring). ``view_port``:
    also run ``antisway view`` on 127.0.0.1 at that port; ``plots=False``: metrics.json
    without the plots."""
    del config_path  # cfg is already loaded from it; a scenario's own file replaces it
    scenario = load_scenario(scenario_path)
    eff = effective_config(scenario, cfg, overrides, mode)
    if eff.sim.mode == "realtime":
        needs = [
            key
            for key, value in (
                ("disturbances", scenario.disturbances),
                ("initial_state", scenario.initial_state),
                ("initial_tilt_deg", scenario.initial_tilt_deg),
            )
            if value
        ]
        if needs:
            raise ConfigError(
                [
                    f"{scenario.source}: {', '.join(needs)}: need lockstep (--lockstep): in "
                    "realtime the sim's clock and plant run before the controller is up"
                ]
            )
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    run_dir = Path(out_dir) if out_dir is not None else Path("runs") / f"{stamp}-{scenario.name}"
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(dump_yaml(eff), encoding="utf-8")
    run = Run(eff, scenario, run_dir, view_port)
    try:
        run.execute()
    except _Interrupted:
        print(f"\nantisway run: interrupted; partial recording in {run_dir}", file=sys.stderr)
        return 130
    except RunError as exc:
        print(f"\nantisway run: {exc}", file=sys.stderr)
        return 1
    metrics = write_report(read_recording(run.recording_path), run_dir, plots)
    print(summary(metrics))
    print(f"report: {run_dir}")
    return 0 if metrics["passed"] else 1


class Run:
    """One run: processes, the session, the recording and the scenario's playback.

    Args:
        cfg: the effective config (written to ``run_dir/config.yaml`` already).
        scenario: what to play.
        run_dir: where the logs and the recording go.
        view_port: also run ``antisway view`` on this port (None: no view).
    """

    def __init__(
        self, cfg: Config, scenario: Scenario, run_dir: Path, view_port: int | None = None
    ) -> None:
        self.cfg = cfg
        self.view_port = view_port
        self.scenario = scenario
        self.run_dir = run_dir
        self.recording_path = run_dir / "recording.mcap"
        self.keys = bus.keys(cfg.bus.rig)
        self.lockstep = cfg.sim.mode == "lockstep"
        self.procs: dict[str, subprocess.Popen] = {}
        self.done = threading.Event()
        self.interrupted = threading.Event()
        self.lock = threading.Lock()
        self.t0: float | None = 0.0 if self.lockstep else None
        self.last_state: _Heard | None = None
        self.last_state_at: float | None = None
        self.sway_deg: float | None = None  # the last truth's, for the progress
        self.rig = rig_of(cfg.truth)
        self.truth_seq = -1  # the newest truth's seq
        self.final: tuple[int, float] | None = None  # the last state's seq, and when it came
        self.state_t: dict[int, float] = {}  # seq → t of the states seen before t0
        self.targets_sent = False
        self.law = "-"
        self.solve_us: float | None = None
        self.recorder: Recorder | None = None
        self.tty = sys.stderr.isatty()
        self.next_progress = 0.0  # monotonic time of the next progress output
        # Targets go out from their own thread: a put inside a Zenoh callback can block
        # on the session's queues while the callback holds up their draining (a deadlock
        # observed on a loaded machine).
        self.outbox: queue.SimpleQueue[Target | None] = queue.SimpleQueue()

    # -- the whole run ----------------------------------------------------------------
    def execute(self) -> None:
        """Run to the end; raises RunError or _Interrupted. Nothing is left running."""

        def on_signal(signum: int, _frame: object) -> None:
            self.interrupted.set()

        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        session = None
        try:
            self.recorder = Recorder(
                self.recording_path,
                self.cfg,
                {"scenario": self.scenario.to_dict()},
            )
            self._start("sim")
            session = self._open_session()
            session.declare_subscriber(f"antisway/{self.keys.rig}/**", self._on_sample)
            sender = threading.Thread(
                target=self._send_targets,
                args=(bus.declare_publisher(session, self.keys.target, "target"),),
                name="targets",
                daemon=True,
            )
            sender.start()
            started = time.monotonic()
            self._wait_alive(session, self.keys.alive_sim, "sim")
            if self.view_port is not None:
                self._start("view", "--port", str(self.view_port), "--tune")
            self._start("controller")
            self._wait_alive(session, self.keys.alive_controller, "controller")
            if self.lockstep:  # the scenario's clock is the sim's, from 0: send them now
                with self.lock:
                    self._send_all_targets(0.0)
            if self.view_port is not None:  # up before the play, so it shows the start
                self._wait_alive(session, self.keys.topic("alive/view"), "view")
            view = f", live on ws://127.0.0.1:{self.view_port}" if self.view_port else ""
            print(
                f"antisway run: {self.scenario.name}, {self.cfg.sim.mode}, rig "
                f"{self.keys.rig!r}: nodes up in {time.monotonic() - started:.1f} s{view}",
                file=sys.stderr,
                flush=True,
            )
            self._play()
        finally:
            self.outbox.put(None)
            self._stop_all()
            if session is not None:
                session.close()
            if self.recorder is not None:
                self.recorder.add_metadata("run", {"t0": self.t0 or 0.0, "mode": self.cfg.sim.mode})
                self.recorder.close()
            for s, handler in previous.items():
                signal.signal(s, handler)

    def _check(self) -> None:
        """Raise if interrupted or a node has exited."""
        if self.interrupted.is_set():
            raise _Interrupted
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                raise RunError(
                    f"the {name} node exited with code {proc.returncode}{self._log(name)}"
                )

    def _log(self, name: str) -> str:
        path = self.run_dir / f"{name}.log"
        try:
            tail = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()[-8:]
        except OSError:
            return ""
        return f"; {path} ends:\n  " + "\n  ".join(tail) if tail else f" ({path} is empty)"

    # -- processes --------------------------------------------------------------------
    def _start(self, name: str, *args: str) -> None:
        self._check()
        with open(self.run_dir / f"{name}.log", "wb") as log:
            self.procs[name] = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "antisway.cli",
                    name,
                    "--config",
                    str(self.run_dir / "config.yaml"),
                    *args,
                ],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,  # its own group: a Ctrl-C reaches only the runner
            )

    def _stop_all(self) -> None:
        """SIGTERM every node's group, wait, SIGKILL what is left."""
        for proc in self.procs.values():
            _signal_group(proc, signal.SIGTERM)
        give_up = time.monotonic() + STOP_TIMEOUT_S
        for proc in self.procs.values():
            try:
                proc.wait(max(give_up - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.wait()

    # -- the bus ----------------------------------------------------------------------
    def _open_session(self) -> zenoh.Session:
        """A client session on the sim's endpoint, retried while the sim starts."""
        settings = dataclasses.replace(self.cfg.bus, mode="client")
        give_up = time.monotonic() + START_TIMEOUT_S
        while True:
            self._check()
            try:
                return bus.open_session(settings, listen=False, role="operator")
            except zenoh.ZError as exc:
                if time.monotonic() > give_up:
                    raise RunError(
                        f"cannot reach the sim at {', '.join(settings.connect)} after "
                        f"{START_TIMEOUT_S:.0f} s: {exc}{self._log('sim')}"
                    ) from None
            time.sleep(0.1)

    def _wait_alive(self, session: zenoh.Session, key: str, name: str) -> None:
        give_up = time.monotonic() + START_TIMEOUT_S
        while True:
            self._check()
            if any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5)):
                return
            if time.monotonic() > give_up:
                raise RunError(
                    f"the {name} node did not come up within {START_TIMEOUT_S:.0f} s "
                    f"(no liveliness token {key}){self._log(name)}"
                )
            time.sleep(0.05)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Every message of the rig (Zenoh thread): record it, then act on it."""
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        recorder = self.recorder
        if recorder is not None and not self.done.is_set():
            recorder.add(key, payload)
        topic = key.rsplit("/", 1)[-1]
        try:
            if topic == "state":
                self._on_state(_heard(_Heard, payload))
            elif topic == "truth":
                truth = _heard(_HeardTruth, payload)
                self.sway_deg = float(self.rig.sway_deg(truth.x))
                with self.lock:
                    self.truth_seq = max(self.truth_seq, truth.seq)
                    if self.final is not None and self.truth_seq >= self.final[0]:
                        self.done.set()
            elif topic == "cmd":
                self._on_cmd(payload)
            elif topic == "status" and b'"controller"' in payload:
                status = decode(ControllerStatus, payload)
                if status.solve_time_us is not None:
                    self.solve_us = status.solve_time_us.median
        except MessageError:
            pass  # recorded as it came; the report counts what does not decode

    def _on_cmd(self, payload: bytes) -> None:
        cmd = _heard(_HeardCommand, payload)
        self.law = cmd.law
        with self.lock:
            if self.t0 is None and cmd.seq in self.state_t:  # realtime: the scenario starts
                self.t0 = self.state_t[cmd.seq]
                self.state_t.clear()

    def _on_state(self, state: _Heard) -> None:
        with self.lock:
            self.last_state, self.last_state_at = state, time.monotonic()
            if self.t0 is None:
                self.state_t[state.seq] = state.t
                return
            t = state.t - self.t0
            self._send_all_targets(state.t)
            if self.final is None and (
                t >= self.scenario.duration_s - 1e-9 or state.fault is not None
            ):
                # the end: once the truth beside this state is recorded too (its topic is
                # not the states' real-time one), or FINAL_TRUTH_WAIT_S later without it
                self.final = (state.seq, time.monotonic())
                if self.truth_seq >= state.seq:
                    self.done.set()

    def _send_all_targets(self, now: float) -> None:
        """Queue the scenario's targets once (call under ``lock``, t0 known), each stamped
        with the sim time it is for (not before ``now``): the controller holds them and
        starts each move at exactly that state. In lockstep they go out once the
        controller is up, as the sim's first states do: they repeat as long as the
        targets arrive before their time (on a heavily loaded machine one arrived 0.9 s of
        sim time late, README's known limits)."""
        if self.targets_sent:
            return
        for seq, move in enumerate(self.scenario.targets):
            at = max(now, self.t0 + move.t)
            self.outbox.put(Target(seq=seq, t=at, position=move.position))
        self.targets_sent = True

    def _send_targets(self, publisher: zenoh.Publisher) -> None:
        while (msg := self.outbox.get()) is not None:
            bus.publish(publisher, msg)

    # -- playback ---------------------------------------------------------------------
    def _play(self) -> None:
        """Wait for the end, showing the progress; watch the nodes and the states."""
        started = time.monotonic()
        while not self.done.wait(0.1):
            if self.final is not None and time.monotonic() - self.final[1] > FINAL_TRUTH_WAIT_S:
                self.done.set()  # a rig that publishes no truth
                break
            self._check()
            with self.lock:
                state, at, t0 = self.last_state, self.last_state_at, self.t0
            silent = time.monotonic() - (at if at is not None else started)
            if silent > STATE_TIMEOUT_S:
                what = "no state arrived" if at is None else "the states stopped"
                raise RunError(f"{what} for {STATE_TIMEOUT_S:.0f} s{self._log('sim')}")
            if state is not None:
                self._progress(state, t0)
        if self.last_state is not None:
            self._progress(self.last_state, self.t0, final=True)
        if self.tty:
            print(file=sys.stderr)
        if self.last_state is not None and self.last_state.fault:
            print(f"antisway run: the sim stopped: {self.last_state.fault}", file=sys.stderr)

    def _progress(self, state: _Heard, t0: float | None, final: bool = False) -> None:
        """On a terminal, the progress bar redrawn in place; in a log, a line per
        :data:`LOG_PROGRESS_PERIOD_S` (and the last one)."""
        now = time.monotonic()
        if not (self.tty or final or now >= self.next_progress):
            return
        self.next_progress = max(self.next_progress + LOG_PROGRESS_PERIOD_S, now)
        print(self._progress_text(state, t0), end="", file=sys.stderr, flush=True)

    def _progress_text(self, state: _Heard, t0: float | None) -> str:
        sway = "  -  " if self.sway_deg is None else f"{self.sway_deg:5.2f}"
        duration = self.scenario.duration_s
        solve = "-" if self.solve_us is None else f"{self.solve_us:.0f}"
        facts = f"sway {sway}°  solve {solve:>5} µs  law {self.law:<8}"
        if t0 is None:
            t, when = 0.0, "waiting for the controller"
        else:
            t = min(max(state.t - t0, 0.0), duration)
            when = f"t {t:6.2f}/{duration:g} s"
        if not self.tty:
            return f"{when}  {facts}\n"
        width = max(10, min(40, shutil.get_terminal_size().columns - len(when) - len(facts) - 12))
        filled = round(width * t / duration) if duration > 0 else width
        bar = "█" * filled + "░" * (width - filled)
        return f"\r{bar} {100 * t / duration if duration > 0 else 100:3.0f}%  {when}  {facts}"


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
