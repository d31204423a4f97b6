"""Helpers for tests of a site: ``antisway router`` as the meeting point, every node and
tool its client (``bus.topology: router``), each process maybe reaching it through its
own endpoint (a fault-injecting proxy's)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import zenoh

from antisway import bus
from antisway.config import BusSettings
from tests.helpers import ROOT

#: The crane: its safe action (braking) is safe, so a cut link tests the network only.
HANGING = ROOT / "config" / "hanging.yaml"
#: The inverted pole (the default configuration): its safe action holds it upright.
INVERTED = ROOT / "config" / "default.yaml"


def site_args(
    config: Path, rig: str, listen: str, connect: str | None = None, sets: tuple[str, ...] = ()
) -> list[str]:
    """``antisway`` arguments for ``config`` on a site: rig ``rig``, the router listening
    on ``listen``, this process connecting to ``connect`` (default: ``listen``), plus
    ``sets`` (KEY.PATH=VALUE)."""
    overrides = (
        "bus.topology=router",
        "bus.mode=client",
        f"bus.rig={rig}",
        f"bus.listen=[{listen}]",
        f"bus.connect=[{connect or listen}]",
        *sets,
    )
    return ["--config", str(config), *(a for o in overrides for a in ("--set", o))]


def client_session(rig: str, connect: str, *, remote: bool = False) -> zenoh.Session:
    """A tool's session: a client of the router at ``connect``, with no login.

    ``remote``: as from another machine, with Zenoh's shared memory off. On one host Zenoh
    moves every payload of 3 kB or more (``transport/shared_memory/transport_optimization``)
    through shared memory and only a descriptor through the link, so a proxy's bandwidth
    limit would not hold back the controller's plans (5.5 kB each)."""
    settings = BusSettings(rig=rig, mode="client", connect=(connect,), topology="router")
    config = bus.session_config(settings, listen=False, role="viewer")
    if remote:
        config.insert_json5("transport/shared_memory/enabled", "false")
    return zenoh.open(config)


def make_certificates(folder: Path, name: str = "localhost") -> dict[str, Path]:
    """A site CA and a router certificate for localhost signed by it, with common name
    ``name`` (PEM files in ``folder``: ``ca.pem``, ``router.key``, ``router.pem``)."""

    def openssl(command: str) -> None:
        subprocess.run(["openssl", *command.split()], cwd=folder, check=True, capture_output=True)

    openssl(
        "req -x509 -newkey rsa:2048 -nodes -days 2 -subj /CN=antisway-test-CA "
        "-keyout ca.key -out ca.pem"
    )
    openssl(f"req -newkey rsa:2048 -nodes -subj /CN={name} -keyout router.key -out router.csr")
    (folder / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    openssl(
        "x509 -req -in router.csr -CA ca.pem -CAkey ca.key -CAcreateserial -days 2 "
        "-extfile san.ext -out router.pem"
    )
    return {file: folder / file for file in ("ca.pem", "router.key", "router.pem")}
