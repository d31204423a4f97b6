"""``antisway.bus.router_config``: the router's Zenoh config from the settings, without a
session: its links to other routers (``bus.router.connect``, ``bus.router.login``) and the
forwarding that no slow link can stall (docs/faults.md)."""

from __future__ import annotations

import json

import pytest

from antisway import bus
from antisway.config import BusSettings, ConfigError, Credential, RouterSettings, load_config
from tests.helpers import ROOT


def router_json(router: RouterSettings, key: str):
    settings = BusSettings(mode="client", topology="router", router=router)
    return json.loads(bus.router_config(settings).get_json(key))


def test_the_control_topics_are_forwarded_with_drop_after_the_sites_own_qos_rules(tmp_path):
    site = tmp_path / "router.json5"
    own = {"id": "site_rule", "messages": ["put"], "key_exprs": ["x/**"], "overwrite": {}}
    site.write_text(json.dumps({"qos": {"network": [own]}}), encoding="utf-8")
    rules = router_json(RouterSettings(zenoh_config=str(site)), "qos/network")
    assert [r["id"] for r in rules] == ["site_rule", "antisway_control_never_waits"]
    never_wait = rules[1]
    assert never_wait["flows"] == ["egress"]
    assert never_wait["overwrite"]["congestion_control"] == "drop"
    assert sorted(never_wait["key_exprs"]) == ["antisway/*/cmd", "antisway/*/state"]
    queue = router_json(RouterSettings(), "transport/link/tx/queue/size")
    assert queue["real_time"] == bus.ROUTER_REALTIME_BATCHES
    tcp = router_json(RouterSettings(), "transport/link/tcp")
    assert tcp["so_sndbuf"] == bus.ROUTER_SEND_BUFFER_BYTES
    drop = router_json(RouterSettings(), "transport/link/tx/queue/congestion_control/drop")
    assert drop["wait_before_drop"] == bus.ROUTER_WAIT_BEFORE_DROP_US == 0


def test_a_router_links_to_the_routers_of_connect_with_its_login(tmp_path):
    password = tmp_path / "cell-b.password"
    password.write_text("secret\n", encoding="utf-8")
    router = RouterSettings(
        connect=("tls/localhost:7450",), login=Credential("cell-b", str(password))
    )
    assert router_json(router, "connect/endpoints") == ["tls/localhost:7450"]
    assert router_json(router, "connect/retry") == bus.CONNECT_RETRY
    login = router_json(router, "transport/auth/usrpwd")
    assert (login["user"], login["password"]) == ("cell-b", "secret")
    assert router_json(RouterSettings(), "connect/endpoints") == []


def test_the_site_configs_resolve_the_links_login_and_refuse_a_bad_endpoint():
    cell_b = load_config(ROOT / "config" / "site" / "cell_b.yaml")
    assert cell_b.bus.router.login.password_file == str(ROOT / "config/site/cell-b.password")
    with pytest.raises(ConfigError, match=r"bus\.router\.connect"):
        load_config(ROOT / "config" / "site" / "cell_b.yaml", ["bus.router.connect=[nowhere]"])
