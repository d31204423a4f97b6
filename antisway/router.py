"""``antisway router``: a site's Zenoh router, the meeting point of many rigs and tools.

A Python Zenoh session in router mode (no ``zenohd`` binary needed) listening on
``bus.listen``, with the authentication (``usrpwd`` against ``bus.router.users_file``)
and access-control rules (``bus.router.zenoh_config``) of :func:`antisway.bus.router_config`.
Every node and tool of a ``topology: router`` config is a client of it; it enforces the
rules on their links. With ``bus.router.connect`` it also links to other routers, one a
cell of the site (config/site/), and enforces the rules on those links too. It holds no
rig state: it can be restarted, and the clients reconnect. SIGINT or SIGTERM stops it
(exit 0).
"""

from __future__ import annotations

import sys
import threading

import zenoh

from antisway import bus
from antisway.config import Config
from antisway.daemon import serve


class RouterNode:
    """The router's session; :meth:`run` until ``stop`` is set."""

    def __init__(self, cfg: Config) -> None:
        self.stop = threading.Event()
        self.session = zenoh.open(bus.router_config(cfg.bus))

    def run(self) -> None:
        while not self.stop.wait(0.2):
            pass

    def close(self) -> None:
        self.session.close()


def main(cfg: Config) -> int:
    """Run the router until SIGINT or SIGTERM; 0 after a stop, 1 if it cannot open, 2
    for a config whose sim is the meeting point itself (``bus.topology: sim``)."""
    if cfg.bus.topology != "router":
        print(
            "antisway router: bad configuration: bus.topology is 'sim', so the sim itself "
            f"listens on {', '.join(cfg.bus.listen)}; set bus.topology: router (and "
            "bus.mode: client) to put a router there",
            file=sys.stderr,
        )
        return 2

    def describe(node: RouterNode) -> str:
        router = cfg.bus.router
        auth = f"usrpwd, {router.users_file}" if router.users_file else "none"
        text = (
            f"zid {node.session.info.zid()}, listening on {', '.join(cfg.bus.listen)}; "
            f"authentication: {auth}; Zenoh config: {router.zenoh_config or 'none'}"
        )
        if router.connect:
            login = router.login.user if router.login else "no login"
            text += f"; linking to {', '.join(router.connect)} as {login}"
        return text

    return serve("router", lambda: RouterNode(cfg), describe)
