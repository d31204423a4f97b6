"""The hoisting crane as a configuration (config/crane_hoist.yaml), in-process: its
validation, the target frame (antisway/rig.py) and where the shell converts through it
(the scenario's checks, the controller node's loop, the scene)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from foxglove.messages import SceneUpdate
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from hypothesis import given, settings
from hypothesis import strategies as st

from antisway.closed_loop import run_loop, tilted_state
from antisway.config import ConfigError, dump_yaml, load_config
from antisway.control_loop import ControlLoop, telemetry_message
from antisway.messages import Plan, State, Target
from antisway.rig import HoistRig, HoistRigParams, PoleRig, rig_of
from antisway.scenario import effective_config, load_scenario
from antisway.scene import Telemetry, scene_update
from controller.plant_models import HoistModel
from model import PlantParams
from model.hoist import HoistParams
from sim import Simulator
from tests.helpers import DETERMINISTIC, ROOT

HOIST = ROOT / "config" / "crane_hoist.yaml"
#: The shipped crane's rope at the start, m.
ROPE = 2.0
GOOD = {
    "name": "t",
    "duration_s": 2.0,
    "config": str(HOIST),
    "pass": {
        "max_sway_deg": 10.0,
        "residual_sway_deg": 0.1,
        "settle_time_s": 1.0,
        "position_tolerance_m": 0.01,
    },
}


def hoist(*overrides: str):
    return load_config(HOIST, [*DETERMINISTIC, *overrides])


def errors(path: Path | None, *overrides: str) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(path, list(overrides))
    return str(info.value)


def test_the_shipped_crane_is_a_hoist_params_with_its_rope_and_speed_drives():
    cfg = hoist()
    assert isinstance(cfg.plant, HoistRigParams) and isinstance(cfg.plant, HoistParams)
    assert (cfg.plant.length_min, cfg.plant.length_max, cfg.plant.rope_length) == (0.5, 3.0, ROPE)
    assert cfg.controller.drive.mode == cfg.sim.actuator.mode == "speed"
    start = np.array(cfg.rig_sim.initial_state)
    assert start[2] == ROPE and not np.any(np.delete(start, 2))
    sim = Simulator(cfg.truth, cfg.rig_sim, cfg.sim_dt)  # at rest on 2 m of rope
    assert sim.state[2] == ROPE
    assert isinstance(load_config(None).plant, PlantParams)  # the default: the inverted pole


def test_the_crane_dumps_and_loads_back_equal(tmp_path):
    cfg = hoist("sim.plant.m_s=1.3")
    (tmp_path / "shown.yaml").write_text(dump_yaml(cfg))
    assert load_config(tmp_path / "shown.yaml") == cfg


@pytest.mark.parametrize("factor", [0.7, 1.3])
def test_the_truths_load_mass_may_differ_by_30_percent(factor):
    cfg = hoist(f"sim.plant.m_s={factor}")
    assert isinstance(cfg.truth, HoistRigParams)
    assert cfg.truth.m_s == pytest.approx(factor) and cfg.plant.m_s == 1.0
    assert cfg.truth.rope_length == cfg.plant.rope_length


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (
            ["plant.configuration=hoits"],
            "plant.configuration = \"hoits\": expected one of 'inverted', 'hanging', 'hoist'",
        ),
        (
            ["plant.rope_length=3.5"],
            "plant.rope_length = 3.5: must be within the winch's "
            "range [length_min, length_max] = [0.5, 3.0] m",
        ),
        (["plant.length_max=0.4"], "plant.length_max = 0.4: must be > length_min = 0.5"),
        (
            ["plant.l=1.0"],
            "plant.l: a key of configuration 'inverted', not of configuration 'hoist'",
        ),
        (["plant.m_tt=3"], "plant.m_tt: unknown key (did you mean 'm_t'?)"),
        (["plant.m_w=-1"], "plant.m_w = -1.0: must be a finite number > 0"),
        (["sim.plant.l=1.0"], "sim.plant.l = 1.0: is not a parameter of HoistRigParams"),
        (
            ["sim.actuator.mode=force"],
            "sim.actuator.mode = \"force\": must be controller.drive.mode = 'speed'",
        ),
        (
            [
                "controller.drive.mode=force",
                "sim.actuator.mode=force",
                "controller.limits.force_min=[-60, -60, -40]",
                "controller.limits.force_max=[60, 60, -12]",
            ],
            "controller.limits.force_max = [60.0, 60.0, -12.0]: z must be above the winch's "
            "hold −m_s g = -9.81 N",
        ),
        (  # paying out at 9 m/s² the load would hang on 8 % of its weight
            ["controller.drive.max_accel=[5, 5, 9]"],
            "controller.drive.max_accel = [5.0, 5.0, 9.0]: z must be at most "
            "(1 − MIN_TENSION_FRACTION)·g = 7.848 m/s²",
        ),
    ],
)
def test_a_bad_crane_is_refused_naming_the_key_and_why(overrides, expected):
    message = errors(HOIST, *overrides)
    assert expected in message
    assert "--set" in message  # the override's, not the file's


def test_a_crane_key_on_the_pole_is_refused_naming_the_configuration_it_belongs_to():
    assert "plant.m_t: a key of configuration 'hoist', not of configuration 'inverted'" in (
        errors(None, "plant.m_t=10")
    )


# -- the target frame ---------------------------------------------------------------
points = st.lists(st.floats(-10, 10), min_size=3, max_size=3)


@settings(max_examples=100, deadline=None)
@given(point=points, rope=st.floats(0.5, 3.0))
def test_a_target_goes_to_the_controller_and_back_unchanged(point, rope):
    rig = rig_of(HoistRigParams(length_min=0.5, length_max=3.0, rope_length=rope))
    world = rig.to_controller(point)
    assert world[2] == pytest.approx(point[2] - rope)  # the load hangs at z = −L
    assert np.allclose(world[:2], point[:2])  # x and y are the world's
    assert np.allclose(rig.from_controller(world), point)


@settings(max_examples=100, deadline=None)
@given(x=st.floats(-2, 2), y=st.floats(-2, 2), z=st.floats(-0.9, 1.4))
def test_the_load_at_rest_at_a_target_is_there_in_the_target_frame(x, y, z):
    """z lifts the load from its rest at the start: the rope is 2 − z long."""
    rig = rig_of(hoist().plant)
    target = np.array([x, y, z])
    at_rest = HoistModel(rig.params, 1.0).rest_state(rig.to_controller(target))
    assert at_rest[2] == pytest.approx(ROPE - z)
    assert np.allclose(rig.from_controller(rig.tracked(at_rest)), target)
    assert np.allclose(rig.from_controller(rig.pivot(at_rest)), [x, y, ROPE])


def test_the_poles_target_frame_is_the_world_frame():
    rig = rig_of(PlantParams())
    assert isinstance(rig, PoleRig) and isinstance(rig_of(hoist().plant), HoistRig)
    assert np.array_equal(rig.to_controller([0.1, 0.2, 0.3]), [0.1, 0.2, 0.3])
    assert rig.in_controller_words([0.1, 0.2, 0.3]) == ""


# -- where the shell converts -------------------------------------------------------
def write(tmp_path: Path, **changes) -> Path:
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({**GOOD, **changes}), encoding="utf-8")
    return path


def test_a_scenario_target_is_checked_against_the_workspace_in_the_target_frame(tmp_path):
    """The crane's workspace z [-3, -0.5] m is [-1, 1.5] m measured from the load's rest."""
    inside = write(tmp_path, targets=[{"t": 0.1, "position": [2.0, -2.0, 1.5]}])
    effective_config(load_scenario(inside), hoist(), (), "lockstep")
    outside = write(tmp_path, targets=[{"t": 0.1, "position": [0.0, 0.0, 1.6]}])
    with pytest.raises(ConfigError) as info:
        effective_config(load_scenario(outside), hoist(), (), "lockstep")
    assert "here in the target frame): z = 1.6 not in [-1.0, 1.5]" in str(info.value)


def test_a_tilted_start_tilts_the_rope_at_its_length(tmp_path):
    path = write(tmp_path, initial_tilt_deg=[0.0, 30.0])
    x0 = effective_config(load_scenario(path), hoist(), (), "lockstep").sim.initial_state
    assert x0[2] == ROPE and x0[6] == pytest.approx(-ROPE * 0.5)


def perfect(k: int, x, dt: float = 0.02) -> State:
    return State.perfect(seq=k, t=k * dt, x=x)


def test_the_loop_takes_targets_and_gives_reference_and_status_in_the_target_frame():
    cfg = hoist()
    loop = ControlLoop(cfg)
    x0 = cfg.rig_sim.initial_state
    loop.target(Target(seq=0, t=0.0, position=[0.5, 0.0, 1.2]))
    _, out = loop.state(perfect(0, x0), now=0.0)
    assert np.allclose(loop.ctl.reference.target, [0.5, 0.0, 1.2 - ROPE])  # the world's
    assert loop.status().target == pytest.approx((0.5, 0.0, 1.2))
    (reference,) = [item for item in out if item[0] == "reference"]
    assert np.allclose(reference[2], [0.0, 0.0, 0.0])  # the load's start is the origin
    (plan,) = [item for item in out if item[0] == "plan"]
    msg = telemetry_message(plan, 0, 0.0, cfg)
    assert isinstance(msg, Plan)
    assert msg.end_effector[0] == pytest.approx((0.0, 0.0, ROPE), abs=1e-3)  # the trolley
    assert msg.sphere[0] == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)  # the load


def test_a_target_beyond_the_winch_is_refused_naming_both_frames():
    cfg = hoist()
    loop = ControlLoop(cfg)
    loop.state(perfect(0, cfg.rig_sim.initial_state), now=0.0)
    out = loop.target(Target(seq=3, t=0.0, position=[0.0, 0.0, 1.5]))  # the workspace's top
    assert out == []
    out = loop.target(Target(seq=4, t=0.0, position=[0.0, 0.0, 1.7]))  # a 0.3 m rope
    (event,) = out
    assert event[1] == "target_rejected"
    assert "target 4 (the controller's [0, 0, -0.3])" in event[2]
    assert loop.counts.targets_rejected == 1


def decoded(update: SceneUpdate):
    """A foxglove.SceneUpdate as a protobuf message, read with its own schema."""
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(update.get_schema().data).file:
        pool.Add(f)
    kind = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate"))
    return kind.FromString(update.encode())


def test_the_scene_hangs_the_load_from_the_trolley_on_the_ropes_length():
    rig = rig_of(hoist().plant)
    x = np.zeros(10)
    x[2] = 1.2  # lifted 0.8 m
    x[6] = 0.3  # swinging out along x
    update = scene_update(tuple(x), rig, Telemetry(), 0)
    (entity,) = decoded(update).entities
    trolley, load = (entity.lines[0].points[i] for i in (0, 1))
    assert (trolley.x, trolley.y, trolley.z) == pytest.approx((0.0, 0.0, ROPE))
    drop = np.sqrt(1.2**2 - 0.3**2)
    assert (load.x, load.y, load.z) == pytest.approx((0.3, 0.0, ROPE - drop))
    assert np.hypot(load.x - trolley.x, load.z - trolley.z) == pytest.approx(1.2)


def test_the_librarys_closed_loop_runs_the_shipped_crane():
    """antisway.closed_loop (the benches' runner) on the crane: its start from the rope's
    length, its sway at the rope's length; targets in the controller's world frame."""
    cfg = hoist()
    rig = rig_of(cfg.truth)
    target = rig.to_controller([0.5, 0.0, 0.5])  # lift 0.5 m: the rope to 1.5 m
    trace = run_loop(cfg, target, 5.0)
    assert trace.x[0, 2] == ROPE and trace.final[2] == pytest.approx(1.5, abs=0.01)
    assert np.allclose(rig.from_controller(rig.load(trace.final)), [0.5, 0.0, 0.5], atol=0.01)
    assert trace.sway_deg.max() < cfg.controller.limits.sway_deg
    assert trace.sway_deg[-1] < 0.1
    tilted = tilted_state(cfg, 30.0)
    assert tilted[2] == ROPE and tilted[6] == pytest.approx(ROPE / 2)
