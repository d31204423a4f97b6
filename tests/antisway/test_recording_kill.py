"""No data lost: a recorder killed with SIGKILL mid-run (``antisway record``, and
``antisway run``'s own recording) leaves an MCAP file that the reference reader reads
to the cut, holding every message up to the last chunk it wrote
(:mod:`antisway.recording`: bounded chunks, flushed every ``FLUSH_PERIOD_S``).

Each test waits until the file on disk, read while the recorder runs, holds messages
that arrived after it started (so the periodic flush has worked more than once), then
kills it and reads it again."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader

from antisway.messages import State
from antisway.recording import read_recording
from tests.helpers.live import Collector, wait_until
from tests.helpers.runs import diagnosis, kill_processes_mentioning, shortened

pytestmark = pytest.mark.slow

#: Generous for a loaded 2-core machine, s.
START_S = 60.0


def recorded_seqs(path: Path, topic: str = "state") -> list[int]:
    """The seqs of ``topic`` in the recording at ``path`` as it is on disk now."""
    if not path.exists() or path.stat().st_size == 0:
        return []
    try:
        return [m.seq for _, m in read_recording(path).messages.get(topic, [])]
    except ValueError:  # the header and config metadata are not on disk yet
        return []


def reference_reader_messages(path: Path) -> tuple[int, str]:
    """How many messages the ``mcap`` package's stream reader yields from ``path`` before
    it stops, and why it stopped (the cut of a killed recorder's file)."""
    count = 0
    with path.open("rb") as f:
        try:
            for _schema, channel, _message in NonSeekingReader(f).iter_messages(
                log_time_order=False
            ):
                count += not channel.topic.endswith("/scene")
        except Exception as exc:  # the cut: EndOfFile, or a record cut short
            return count, type(exc).__name__
    return count, "footer"


def check_cut_recording(path: Path) -> None:
    """The killed recorder's file: read to the cut by both readers, alike."""
    rec = read_recording(path)
    assert rec.complete is False
    ours = sum(len(v) for v in rec.messages.values()) + sum(rec.undecodable.values())
    theirs, stop = reference_reader_messages(path)
    assert (theirs, stop != "footer") == (ours, True), stop


def test_antisway_record_killed_with_sigkill_keeps_every_message_to_its_last_chunk(
    tmp_path, write_config, spawn, tool_session, bus_keys
):
    config = write_config()
    sim = spawn(["sim", "--config", config])
    sim.wait_for_output("listening on", START_S)
    seen = Collector(tool_session, bus_keys.state, State)
    path = tmp_path / "killed.mcap"
    record = spawn(["record", "--config", config, path])
    record.wait_for_output("recording", START_S)
    first = wait_until(lambda: recorded_seqs(path), START_S, "states on disk")[0]
    later = first + 400  # 2 s of states at 200 Hz: several flushes after the first
    wait_until(lambda: recorded_seqs(path)[-1:] >= [later], START_S, f"state {later} on disk")
    assert record.stop(signal.SIGKILL) == -signal.SIGKILL

    check_cut_recording(path)
    seqs = recorded_seqs(path)
    assert seqs[-1] >= later
    assert seqs == sorted(set(seqs))
    missing = {m.seq for m in seen.snapshot() if seqs[0] <= m.seq <= seqs[-1]} - set(seqs)
    assert not missing, sorted(missing)[:10]


def test_antisway_runs_recording_survives_a_sigkill_of_the_run(tmp_path, write_config, spawn):
    out = tmp_path / "run"
    scenario = shortened("single_move", 120.0, tmp_path)  # still playing when killed
    args = ["run", "--config", write_config(), "--scenario", scenario, "--realtime"]
    run = spawn([*args, "--out", out, "--no-plots"])
    path = out / "recording.mcap"
    first = wait_until(lambda: recorded_seqs(path, "cmd"), START_S * 2, "commands on disk")[0]
    later = first + 200  # 1 s of the controller's commands
    wait_until(lambda: recorded_seqs(path, "cmd")[-1:] >= [later], START_S, f"cmd {later}")
    assert run.stop(signal.SIGKILL) == -signal.SIGKILL, diagnosis(run, out)
    kill_processes_mentioning(str(out))  # its sim and controller, orphaned

    check_cut_recording(path)
    rec = read_recording(path)
    assert {"config", "scenario"} <= set(rec.metadata)
    assert [m.seq for _, m in rec.messages["cmd"]][-1] >= later
    states = [m.seq for _, m in rec.messages["state"]]
    assert states == sorted(set(states))
