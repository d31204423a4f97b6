"""config/secure.yaml with TLS on top: certificates made here (openssl), the router
listening on ``tls/localhost:PORT`` with the same logins and access-control rules, and
the single move played through it. A client that does not trust the site's CA, or one
that speaks plain TCP to the TLS port, cannot open."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest
import zenoh

from antisway import bus
from antisway.bus import free_port
from antisway.config import load_config
from tests.helpers.site import make_certificates

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command"),
]

REPO = Path(__file__).resolve().parents[2]
SECURE = REPO / "config" / "secure.yaml"


def test_the_single_move_passes_through_a_tls_router(spawn, tmp_path, rig):
    certs = make_certificates(tmp_path)
    rules = json.loads(
        zenoh.Config.from_file(str(REPO / "config/secure/router.json5")).get_json("access_control")
    )
    router_config = tmp_path / "router_tls.json5"
    router_config.write_text(
        json.dumps(
            {
                "access_control": rules,
                "transport": {
                    "link": {
                        "tls": {
                            "listen_private_key": str(certs["router.key"]),
                            "listen_certificate": str(certs["router.pem"]),
                        }
                    }
                },
            }
        )
    )
    client_config = tmp_path / "client_tls.json5"
    client_config.write_text(
        json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": str(certs["ca.pem"])}}}})
    )
    port = free_port()
    endpoint = f"tls/localhost:{port}"
    site = [
        "--config",
        str(SECURE),
        "--set",
        f"bus.rig={rig}",
        "--set",
        f"bus.listen=[{endpoint}]",
        "--set",
        f"bus.connect=[{endpoint}]",
        "--set",
        f"bus.zenoh_config={client_config}",
        "--set",
        f"bus.router.zenoh_config={router_config}",
    ]
    router = spawn(["router", *site])
    router.wait_for_output("listening on")

    cfg = load_config(SECURE, [site[i + 1] for i in range(2, len(site), 2)])
    bus.open_session(cfg.bus, listen=False, role="viewer").close()  # trusted, logged in
    untrusting = dataclasses.replace(cfg.bus, zenoh_config=None)
    with pytest.raises(zenoh.ZError):
        bus.open_session(untrusting, listen=False, role="viewer").close()
    plain = dataclasses.replace(cfg.bus, connect=(f"tcp/127.0.0.1:{port}",))
    with pytest.raises(zenoh.ZError):
        bus.open_session(plain, listen=False, role="viewer").close()

    out = tmp_path / "run"
    scenario = REPO / "config" / "scenarios" / "single_move.yaml"
    run = spawn(["run", *site, "--scenario", scenario, "--lockstep", "--out", out, "--no-plots"])
    assert run.popen.wait(150) == 0, run.output()
    assert "scenario single_move (lockstep): PASSED" in run.output()
