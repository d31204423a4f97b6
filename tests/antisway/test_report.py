"""Recordings and their metrics: a hand-made recording with known answers, and a real
run whose recordings (the run's own and ``antisway record``'s) report its metrics.json."""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from antisway.config import Config, load_config
from antisway.messages import Command, ReferenceSample, SimStatus, State, Truth, encode
from antisway.plots import MIN_SPAN, keep_span, make_plots
from antisway.recording import Recorder, read_recording
from antisway.report import main
from antisway.run_metrics import DETERMINISTIC, compute_metrics
from model import NX, POS, SWAY
from tests.helpers.live import ANTISWAY

REPO = Path(__file__).resolve().parents[2]
DT = 0.005
L = Config().plant.l


def sway_at(t: float) -> float:
    """The hand-made run's sway, degrees: 10° at t = 0.1 s, decaying linearly to 0 at 0.5 s."""
    return 0.0 if t < 0.1 or t >= 0.5 else 10.0 * (0.5 - t) / 0.4


def hand_made(path: Path, round_trips_us: list[float] | None = None) -> None:
    """2 s at 200 Hz: the end-effector steps to x = 0.2 m at t = 0.3 s and stays; every
    command arrives 300 µs after its state except seq 50's (10 ms: a deadline miss).
    With ``round_trips_us``, a sim status at t = 1 s reports them."""
    scenario = {
        "name": "hand",
        "duration_s": 2.0,
        "targets": [{"t": 0.0, "position": [0.2, 0.0, 0.0]}],
        "disturbances": [],
        "pass": {
            "max_sway_deg": 9.0,
            "residual_sway_deg": 0.6,
            "settle_time_s": 1.0,
            "position_tolerance_m": 0.01,
            "tracking_rmse_m": None,
        },
    }
    with Recorder(path, Config(), {"scenario": scenario}) as rec:
        key = "antisway/demo/"
        log = 1_000_000_000
        for k in range(401):
            t = k * DT
            x = np.zeros(NX)
            x[POS][0] = 0.2 if t >= 0.3 else 0.0
            x[SWAY][0] = L * math.sin(math.radians(sway_at(t)))
            x = x.tolist()
            rec.add(key + "state", encode(State.perfect(seq=k, t=t, x=x)), log)
            rec.add(key + "truth", encode(Truth(seq=k, t=t, x=x)), log)
            if k % 4 == 0:
                ref = ReferenceSample(
                    seq=k // 4, t=t, position=[0.2, 0, 0], velocity=[0] * 3,
                    acceleration=[0] * 3, done=True,
                )  # fmt: skip
                rec.add(key + "reference", encode(ref), log + 1000)
            latency = 10_000_000 if k == 50 else 300_000
            u = [45.0 if k == 10 else 1.0, 0.0, 21.6]  # 45 N is beyond force_max = 40 N
            rec.add(key + "cmd", encode(Command(seq=k, t=t, u=u, law="mpc")), log + latency)
            log += 5_000_000
        rec.add(key + "cmd", b'{"not": "a command"}', log)
        if round_trips_us is not None:
            status = SimStatus(
                seq=0, t=1.0, mode="realtime", rate_hz=200.0, commands_received=200,
                commands_rejected=0, commands_late=0, fault=None, safe_action=False,
                round_trips_us=round_trips_us,
            )  # fmt: skip
            rec.add(key + "status", encode(status), log)


def test_metrics_of_a_hand_made_recording(tmp_path):
    path = tmp_path / "hand.mcap"
    hand_made(path)
    rec = read_recording(path)
    assert len(rec.messages["state"]) == 401
    assert rec.undecodable == {"cmd": 1}
    m = compute_metrics(rec)
    assert m["scenario"] == "hand"
    assert m["steps"] == 401
    assert m["max_sway_deg"] == pytest.approx(10.0, rel=1e-4)
    assert m["residual_sway_deg"] == 0.0
    # Within 1 cm of the target from 0.3 s on, sway below 0.6° from t = 0.48 s on.
    first_ok = next(k * DT for k in range(401) if k * DT >= 0.3 and sway_at(k * DT) <= 0.6)
    assert first_ok == pytest.approx(0.48)
    assert m["settle_time_s"] == pytest.approx(first_ok)
    assert m["tracking_rmse_m"] == pytest.approx(math.sqrt(15 / 101 * 0.2**2), rel=1e-4)
    assert m["max_force_n"] == [45.0, 0.0, 21.6]
    assert m["force_limit_violations"] == 1
    assert m["loop_latency_us"] == {"median": 300.0, "p99": pytest.approx(300.0), "max": 10000.0}
    assert m["loop_latency_source"] == "recording"  # no sim status: the recorder's times
    assert m["deadline_misses"] == 1
    assert m["laws"] == {"mpc": 401}
    assert m["passed"] is False
    assert m["failed"] == ["max_sway_deg", "force_limit_violations"]


def test_the_loop_latency_is_the_sims_round_trip_when_the_sim_reports_it(tmp_path):
    path = tmp_path / "hand.mcap"
    hand_made(path, round_trips_us=[200.0, 400.0, 6000.0])
    m = compute_metrics(read_recording(path))
    assert m["loop_latency_source"] == "sim"
    assert m["loop_latency_us"]["median"] == 400.0 and m["loop_latency_us"]["max"] == 6000.0
    assert m["deadline_misses"] == 1  # 6 ms > dt = 5 ms


def test_the_scene_channel_draws_the_rig(tmp_path):
    """The reference MCAP reader opens the recording: the topics' JSON-schema channels
    as they were, and the typed (protobuf) scene, decoded with its own schema."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    path = tmp_path / "hand.mcap"
    hand_made(path)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {
            channel.topic: summary.schemas[channel.schema_id]
            for channel in summary.channels.values()
        }
        scenes = [
            (schema, decoded)
            for schema, _, _, decoded in reader.iter_decoded_messages(
                topics=["antisway/demo/scene"]
            )
        ]
    state_schema = schemas["antisway/demo/state"]
    assert (state_schema.name, state_schema.encoding) == ("antisway.state", "jsonschema")
    assert "samples" in json.loads(state_schema.data)["properties"]
    truth_schema = json.loads(schemas["antisway/demo/truth"].data)
    assert truth_schema["properties"]["x"]["maxItems"] == 10
    assert scenes[0][0].name == "foxglove.SceneUpdate"
    assert scenes[0][0].encoding == "protobuf"
    assert 55 <= len(scenes) <= 65  # ~30 Hz over 2 s of sim time
    entities = {e.id: e for e in scenes[-1][1].entities}
    assert set(entities) == {"rig", "reference"}  # no plan in this recording
    rig = entities["rig"]
    assert rig.frame_id == "world"

    def xyz(p) -> list[float]:
        return [p.x, p.y, p.z]

    cube = xyz(rig.cubes[0].pose.position)
    sphere = xyz(rig.spheres[0].pose.position)
    assert cube == [0.2, 0.0, 0.0]
    assert sphere == pytest.approx([0.2, 0.0, L])  # upright at the end
    assert [xyz(p) for p in rig.lines[0].points] == [cube, sphere]
    assert xyz(entities["reference"].cubes[0].pose.position) == [0.2, 0.0, 0.0]


def test_plots_warn_of_nothing_and_keep_a_minimum_span_on_flat_axes(tmp_path):
    import warnings

    import matplotlib.pyplot as plt

    path = tmp_path / "hand.mcap"
    hand_made(path)
    rec = read_recording(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any library warning fails the test
        paths = make_plots(rec, compute_metrics(rec), tmp_path)
    assert {p.stem for p in paths} >= {"position", "sway", "forces", "disturbance"}

    fig, ax = plt.subplots()
    ax.plot([0.0, 1.0, 2.0], [0.0, 1e-15, -1e-15])  # a move along x leaves y at this
    keep_span(ax, MIN_SPAN["position"])
    low, high = ax.get_ylim()
    assert high - low == pytest.approx(0.01) and low < 0 < high
    ax.plot([0.0, 1.0], [0.0, 0.5])  # a real excursion: untouched
    ax.relim()
    ax.autoscale()
    keep_span(ax, MIN_SPAN["position"])
    assert ax.get_ylim()[1] >= 0.5
    plt.close(fig)


def test_report_of_a_file_that_is_not_a_recording(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_text("hello", encoding="utf-8")
    assert main(bad, None) == 2
    assert f"{bad}: not an antisway MCAP recording" in capsys.readouterr().err


@pytest.mark.slow
def test_record_then_report_reproduces_the_runs_metrics(tmp_path, write_config, spawn):
    """A run with a bound it cannot meet: exit 1 naming the criterion; ``antisway report``
    of its recording reproduces metrics.json; ``antisway record`` running beside it
    records the same states."""
    scenario = tmp_path / "strict.yaml"
    text = (REPO / "config/scenarios/single_move.yaml").read_text(encoding="utf-8")
    strict = re.sub(r"max_sway_deg: [0-9.]+", "max_sway_deg: 1.0", text)
    assert strict != text
    scenario.write_text(strict, "utf-8")
    config = write_config(sim={"mode": "lockstep"})
    recorded = tmp_path / "tool.mcap"
    rec = spawn(["record", "--config", config, recorded])
    rec.wait_for_output("recording")
    out = tmp_path / "run"
    run = spawn(["run", "--config", config, "--scenario", scenario, "--out", out, "--no-plots"])
    assert run.popen.wait(120) == 1, run.output()
    assert "failed: max_sway_deg" in run.output()
    assert rec.stop(signal.SIGINT) == 0, rec.output()

    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["failed"] == ["max_sway_deg"]
    again = subprocess.run(
        [ANTISWAY, "report", str(out / "recording.mcap"), "--out", str(tmp_path / "report")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert again.returncode == 1, again.stderr
    reported = json.loads((tmp_path / "report" / "metrics.json").read_text(encoding="utf-8"))
    assert {k: reported[k] for k in DETERMINISTIC} == {k: metrics[k] for k in DETERMINISTIC}
    assert reported == metrics  # the same file: the timing statistics agree too
    for name in ("position", "sway", "forces", "timing", "disturbance", "path_xy"):
        assert (tmp_path / "report" / f"{name}.png").stat().st_size > 10_000

    # The tool connects when the run's sim is up (a peer retries its endpoint), so it
    # may miss the first states; what it has must equal the run's own recording.
    run_states = {m.seq: m for _, m in read_recording(out / "recording.mcap").messages["state"]}
    tool = read_recording(recorded)
    tool_states = {m.seq: m for _, m in tool.messages["state"]}
    common = set(run_states) & set(tool_states)
    assert len(common) > 100, sorted(tool_states)[:5]
    assert all(tool_states[k] == run_states[k] for k in common)
    assert tool.config == load_config(config)
    assert "scenario" not in tool.metadata
    tool_metrics = compute_metrics(tool)
    assert tool_metrics["passed"] is None  # no scenario, no criteria
    assert np.isfinite(tool_metrics["max_sway_deg"])
