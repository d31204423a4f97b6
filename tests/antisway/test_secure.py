"""``config/secure.yaml`` end to end: an authenticating, access-controlled router with
the sim, the controller and the tools as its clients, each with its own login. (Who may
send and receive what, cell by cell, is tests/antisway/test_acl_matrix.py.)"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import zenoh

from antisway import bus
from antisway.config import Config, Credential, Credentials, load_config
from antisway.messages import Command, SimStatus, State, Truth, encode
from model import POS, VEL
from tests.helpers.live import Collector, wait_alive, wait_until

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
SECURE = REPO / "config" / "secure.yaml"
WEIGHT = (2.0 + 0.2) * 9.81


@pytest.fixture
def site(rig, endpoint) -> list[str]:
    """The args that put config/secure.yaml on the test's rig and port."""
    return [
        "--config",
        str(SECURE),
        "--set",
        f"bus.rig={rig}",
        "--set",
        f"bus.listen=[{endpoint}]",
        "--set",
        f"bus.connect=[{endpoint}]",
    ]


def site_config(site: list[str]) -> Config:
    return load_config(site[1], [site[i + 1] for i in range(2, len(site), 2)])


def login(cfg: Config, user: str) -> zenoh.Session:
    """A client session of the router as ``user`` (its password file under config/secure/)."""
    login = Credential(user, str(REPO / "config" / "secure" / f"{user}.password"))
    settings = dataclasses.replace(cfg.bus, credentials=Credentials(viewer=login))
    return bus.open_session(settings, listen=False, role="viewer")


@pytest.fixture
def rig_up(spawn, site):
    """The router, the sim and the controller of the secure site, running."""
    router = spawn(["router", *site])
    router.wait_for_output("listening on")
    sim = spawn(["sim", *site])
    sim.wait_for_output("listening on")
    controller = spawn(["controller", *site])
    controller.wait_for_output("antisway controller:")
    return router, sim, controller


def test_a_viewer_hears_the_states_but_its_commands_never_reach_the_sim(rig_up, site, bus_keys):
    cfg = site_config(site)
    viewer = login(cfg, "viewer")
    watcher = login(cfg, "viewer")  # a second session: hears every cmd the router passes on
    try:
        wait_alive(viewer, bus_keys.alive_controller)
        statuses = Collector(viewer, bus_keys.status, SimStatus)
        binding = statuses.wait_for(
            lambda s: s.controller is not None and s.commands_received > 20, 30.0, "the binding"
        )
        bound = binding.controller
        # A viewer that answers each state first, claiming to be the bound controller.
        pub = bus.declare_publisher(viewer, bus_keys.cmd, "cmd")
        answered: list[State] = []

        def on_state(state: State) -> None:
            cmd = Command(seq=state.seq, t=state.t, u=(60.0, 0, WEIGHT), law="mpc", source=bound)
            pub.put(encode(cmd))
            answered.append(state)

        truths = Collector(viewer, bus_keys.truth, Truth)
        truths.wait_for(lambda t: True, 10.0, "the viewer receiving the truth")
        heard = Collector(watcher, bus_keys.cmd, Command)
        heard.wait_for(lambda c: c.source == bound, 10.0, "the watcher hearing the controller")
        _sub = bus.subscribe(viewer, bus_keys.state, State, on_state, lambda *_: None)
        wait_until(lambda: len(answered) > 300, 30.0, "the viewer receiving states")
        x = np.array([s.x for s in truths.by_seq(s.seq for s in answered[:300])])
        assert np.abs(x[:, :3]).max() < 0.01, "the viewer's commands moved the rig"
        n = len(statuses.snapshot())
        last = wait_until(lambda: statuses.snapshot()[n + 1 :], 5.0, "a later status")[-1]
        # none refused since the binding (the controller's first command may come before
        # the sim sees its token, and is refused as foreign then: a startup race, once)
        assert last.commands_foreign == binding.commands_foreign
        assert last.controller == bound and not last.safe_action
        # the router passed on the controller's commands, never one of the viewer's (the
        # sim's count of late commands is no test of that: a loaded machine makes the
        # bound controller's own late, 8 in one run beside two busy processes)
        commands = heard.snapshot()
        assert len(commands) > 100
        assert not [c for c in commands if tuple(c.u) == (60.0, 0.0, WEIGHT)]
    finally:
        viewer.close()
        watcher.close()


def test_antisway_target_moves_the_rig_and_the_operator_reloads_the_controller(
    rig_up, spawn, site, bus_keys
):
    """``antisway target`` logs in as the operator; so does a reload, which the real
    controller applies (a viewer's is refused: test_acl_matrix.py's reload cells)."""
    cfg = site_config(site)
    viewer = login(cfg, "viewer")
    operator = login(cfg, "operator")
    try:
        wait_alive(viewer, bus_keys.alive_controller)
        states = Collector(viewer, bus_keys.truth, Truth)
        target = spawn(["target", *site, "0.3", "0", "0"])
        assert target.popen.wait(30) == 0, target.output()
        states.wait_for(
            lambda s: abs(s.x[POS][0] - 0.3) < 0.01 and abs(s.x[VEL][0]) < 0.01, 30.0, "arrival"
        )

        change = json.dumps({"controller.weights.position": [40, 40, 40]})
        replies = list(operator.get(bus_keys.config_reload, payload=change, timeout=10.0))
        assert [r.ok.payload.to_string() for r in replies if r.ok] == ["ok"]
    finally:
        operator.close()
        viewer.close()


def test_the_single_move_passes_through_the_router(spawn, site, tmp_path):
    router = spawn(["router", *site])
    router.wait_for_output("listening on")
    out = tmp_path / "run"
    scenario = REPO / "config" / "scenarios" / "single_move.yaml"
    run = spawn(["run", *site, "--scenario", scenario, "--lockstep", "--out", out, "--no-plots"])
    assert run.popen.wait(150) == 0, run.output() + (out / "sim.log").read_text()
    assert "scenario single_move (lockstep): PASSED" in run.output()
    assert load_config(out / "config.yaml").bus.topology == "router"


def test_the_router_refuses_a_config_whose_sim_is_the_meeting_point(spawn, write_config):
    router = spawn(["router", "--config", write_config()])
    assert router.popen.wait(30) == 2
    assert "bus.topology is 'sim'" in router.output()
