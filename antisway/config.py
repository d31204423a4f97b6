"""The configuration: one YAML file plus ``--set`` overrides → one validated, frozen ``Config``.

Defaults live in the settings dataclasses (``model.PlantParams``, ``controller.ControllerSettings``,
``sim.SimSettings``, ``BusSettings`` below); a YAML file only overrides them. Every error names
its source, the dotted key path, the value and the reason, e.g.
``config/x.yaml: controller.horizon = 0: must be >= 1``. This module holds the settings and
the loading; the reflective machinery that reads data into them (and writes the key table
of docs/configuration.md) is :mod:`antisway.config_schema`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from antisway.config_schema import (
    INVALID,
    MAX_DEPTH,
    MAX_VALUES,
    ConfigError,
    SchemaReader,
    key_reference,
    parse_yaml,
    plain,
    to_yaml,
)
from antisway.rig import HoistRigParams, rig_of
from controller import ControllerSettings
from controller.plant_models import plant_model
from model import PlantParams, SettingsError
from model.sensors import Sensors
from sim import SimSettings

__all__ = [
    "MAX_DEPTH",
    "MAX_VALUES",
    "BusSettings",
    "Config",
    "ConfigError",
    "Credential",
    "Credentials",
    "RouterSettings",
    "config_from_dict",
    "config_keys_markdown",
    "config_reference",
    "config_to_dict",
    "deep_merge",
    "dump_yaml",
    "load_config",
    "parse_yaml",
]

_ENDPOINT = re.compile(r"[a-z0-9]+/\S+")


@dataclass(frozen=True)
class Credential:
    """A Zenoh ``usrpwd`` login.

    Attributes:
        user: the user name, as in the router's users file.
        password_file: a file whose first line is the password; relative to the YAML file.
    """

    user: str
    password_file: str

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", self.user):
            raise SettingsError("user", self.user, "must match [A-Za-z0-9_.-]+")


@dataclass(frozen=True)
class Credentials:
    """Who each process is to an authenticating router (None = no login).

    Attributes:
        sim: the sim node's login.
        controller: the controller node's login.
        viewer: the read-only tools' login: ``echo``, ``record``, and ``view`` without
            ``--tune``.
        operator: the login of the tools that act: ``target``, ``run``'s own session (it
            sends the targets), and ``view --tune`` (its panel reloads the controller).
    """

    sim: Credential | None = None
    controller: Credential | None = None
    viewer: Credential | None = None
    operator: Credential | None = None


@dataclass(frozen=True)
class RouterSettings:
    """``antisway router``: the site's Zenoh router (``bus.topology = router``).

    Attributes:
        users_file: the ``usrpwd`` dictionary, one ``user:password`` a line; relative to
            the YAML file; null = no authentication.
        zenoh_config: a raw Zenoh JSON5 config for the router only (access control,
            TLS), merged under ours; relative to the YAML file; null = none.
        connect: Zenoh endpoints of other routers (``antisway router``) this one links to,
            router to router (cells of one site: docs/faults.md); empty = none.
        login: the login this router uses on the routers of ``connect`` (their users
            file lists it, and their access-control rules say what may cross the link).
    """

    users_file: str | None = None
    zenoh_config: str | None = None
    connect: tuple[str, ...] = ()
    login: Credential | None = None

    def __post_init__(self) -> None:
        for endpoint in self.connect:
            if not _ENDPOINT.fullmatch(endpoint):
                raise SettingsError(
                    "connect", self.connect, f"endpoint {endpoint!r} is not like 'tcp/HOST:PORT'"
                )


@dataclass(frozen=True)
class BusSettings:
    """Where and how the nodes meet on Zenoh.

    Attributes:
        rig: the rig's name, the middle of every key expression ``antisway/<rig>/<topic>``
            (letters, digits, ``_`` and ``-``).
        mode: the Zenoh session mode of the nodes and tools, ``peer`` or ``client``.
        listen: Zenoh endpoints the meeting point listens on: the sim node, or
            ``antisway router`` with ``topology: router``.
        connect: Zenoh endpoints the controller node and the tools connect to (and,
            with ``topology: router``, the sim too).
        zenoh_config: path to a raw Zenoh JSON5 config (TLS, access control) that the
            settings above are merged over; relative to the YAML file; null = none.
        topology: ``sim``: the sim node is the rig's meeting point (a peer listening on
            ``listen``); ``router``: an ``antisway router`` is, and every node and tool,
            the sim included, is a client of it (``mode`` must be ``client``).
        credentials: the logins of the nodes and tools for a router with authentication.
        router: the router's own settings (users, access control).
        receive: how the controller node receives states: ``callback`` (it answers in
            Zenoh's callback and sleeps in between) or ``spin`` (its control thread
            polls a queue without sleeping: the path stays hot, and a core stays busy;
            measured in bench/README.md).
    """

    rig: str = "demo"
    mode: Literal["peer", "client"] = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    zenoh_config: str | None = None
    topology: Literal["sim", "router"] = "sim"
    credentials: Credentials = field(default_factory=Credentials)
    router: RouterSettings = field(default_factory=RouterSettings)
    receive: Literal["callback", "spin"] = "callback"

    def __post_init__(self) -> None:
        if self.receive not in ("callback", "spin"):
            raise SettingsError("receive", self.receive, "must be 'callback' or 'spin'")
        if not re.fullmatch(r"[A-Za-z0-9_-]+", self.rig):
            raise SettingsError("rig", self.rig, "must match [A-Za-z0-9_-]+")
        if self.mode not in ("peer", "client"):
            raise SettingsError("mode", self.mode, "must be 'peer' or 'client'")
        if self.topology == "router" and self.mode != "client":
            raise SettingsError(
                "mode",
                self.mode,
                "must be 'client' with topology 'router': the router enforces access "
                "control only on its clients' links",
            )
        for name in ("listen", "connect"):
            for endpoint in getattr(self, name):
                if not _ENDPOINT.fullmatch(endpoint):
                    raise SettingsError(
                        name,
                        getattr(self, name),
                        f"endpoint {endpoint!r} is not like 'tcp/HOST:PORT'",
                    )


#: The bus keys that hold file paths, resolved against the YAML file's folder on load.
_BUS_PATHS = (
    ("credentials", "sim", "password_file"),
    ("credentials", "controller", "password_file"),
    ("credentials", "viewer", "password_file"),
    ("credentials", "operator", "password_file"),
    ("router", "users_file"),
    ("router", "zenoh_config"),
    ("router", "login", "password_file"),
)


def _resolve_bus_paths(bus: dict, folder: Path) -> None:
    """Make the file paths under ``bus`` (:data:`_BUS_PATHS`) absolute, relative to
    ``folder``, in place; a written-out config (``antisway run``) then still finds them."""
    for *parents, name in _BUS_PATHS:
        node: Any = bus
        for part in parents:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict) and isinstance(node.get(name), str):
            node[name] = str((folder / node[name]).resolve())


@dataclass(frozen=True)
class Config:
    """Everything a rig needs: the plant model, its sensors, the controller, the simulator,
    the bus.

    Attributes:
        plant: the plant as the controller believes it: the pole on a cartesian
            end-effector (model.PlantParams, ``configuration`` ``inverted`` or
            ``hanging``) or the hoisting crane (antisway.rig.HoistRigParams,
            ``configuration: hoist``).
    """

    plant: PlantParams | HoistRigParams = field(default_factory=PlantParams)
    sensors: Sensors = field(default_factory=Sensors)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    sim: SimSettings = field(default_factory=SimSettings)
    bus: BusSettings = field(default_factory=BusSettings)

    def __post_init__(self) -> None:
        try:
            self.truth  # noqa: B018 — validates the overridden plant
        except SettingsError as e:
            raise e.within("sim.plant") from None
        drive, actuator = self.controller.drive.mode, self.sim.actuator.mode
        if actuator != drive:
            raise SettingsError(
                "sim.actuator.mode",
                actuator,
                f"must be controller.drive.mode = {drive!r}: the sim would read the "
                f"controller's {'forces' if drive == 'force' else 'speed setpoints'} as "
                f"{'speed setpoints' if drive == 'force' else 'forces'}",
            )
        try:  # the plant with these drives (a hoist's winch must not slacken its rope)
            plant_model(self.plant, self.controller.drive)
        except SettingsError as e:
            raise e.within("controller") from None
        if drive == "force":  # u_z must be able to hold the plant
            hold, name = rig_of(self.plant).hold()
            limits = self.controller.limits
            if not limits.force_min[2] < hold:
                raise SettingsError(
                    "controller.limits.force_min",
                    limits.force_min,
                    f"z must be below {name} = {hold:.4g} N",
                )
            if not hold < limits.force_max[2]:
                raise SettingsError(
                    "controller.limits.force_max",
                    limits.force_max,
                    f"z must be above {name} = {hold:.4g} N",
                )

    @property
    def truth(self) -> PlantParams | HoistRigParams:
        """The simulated plant: ``plant`` with ``sim.plant``'s overrides (model mismatch)."""
        return self.sim.plant.apply(self.plant)

    @property
    def sim_sensors(self) -> Sensors:
        """The simulated rig's sensors: ``sim.sensors``, or ``sensors`` if that is unset."""
        return self.sim.sensors if self.sim.sensors is not None else self.sensors

    @property
    def sim_travel(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The sim's end stops (min, max), m per axis: ``sim.travel_min``/``travel_max``,
        or the controller's workspace widened by ``sim.travel_margin``."""
        limits, margin = self.controller.limits, self.sim.travel_margin
        low = self.sim.travel_min or tuple(v - margin for v in limits.workspace_min)
        high = self.sim.travel_max or tuple(v + margin for v in limits.workspace_max)
        return low, high

    @property
    def rig_sim(self) -> SimSettings:
        """``sim`` with its end stops filled in (:attr:`sim_travel`) and, for a hoisting
        crane without ``sim.initial_state``, its start (the load at rest under the trolley
        on ``plant.rope_length``): the rig the sim node and the library's closed loop
        simulate."""
        low, high = self.sim_travel
        start = self.sim.initial_state or rig_of(self.plant).sim_start()
        return replace(self.sim, travel_min=low, travel_max=high, initial_state=start)

    @property
    def sim_dt(self) -> float:
        """The simulator's step, s: 1/sim.rate_hz, or controller.dt if that is unset."""
        return 1.0 / self.sim.rate_hz if self.sim.rate_hz is not None else self.controller.dt


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Config:
    """The config in YAML file ``path`` (None = all defaults) with ``overrides`` applied.

    Each override is ``dotted.key.path=value``, the value read as YAML
    (``controller.limits.force_max=[30,30,60]``). Raises ConfigError.
    """
    data: Any = {}
    source = "(defaults)"
    if path is not None:
        source = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(
                [f"{source}: cannot read: {getattr(e, 'strerror', None) or e}"]
            ) from None
        data = parse_yaml(text, source)
        bus = data.get("bus") if isinstance(data, dict) else None
        if isinstance(bus, dict) and isinstance(bus.get("zenoh_config"), str):
            bus["zenoh_config"] = str(Path(path).parent / bus["zenoh_config"])
        if isinstance(bus, dict):
            _resolve_bus_paths(bus, Path(path).parent)
    return config_from_dict(data, source, overrides)


def config_from_dict(data: Any, source: str, overrides: Sequence[str] = ()) -> Config:
    """The config a parsed YAML mapping describes, with ``overrides`` (as in
    :func:`load_config`) applied; ``source`` names it in errors. Raises ConfigError."""
    reader = SchemaReader(source, overrides)
    cfg = reader.read(Config, data)
    if cfg is not INVALID:
        for *parents, name in (("zenoh_config",), *_BUS_PATHS):
            node: Any = cfg.bus
            for part in parents:
                node = getattr(node, part)
            value = getattr(node, name) if node is not None else None
            if value is not None and not Path(value).is_file():
                reader.error(".".join(("bus", *parents, name)), value, "no such file")
    reader.raise_errors()
    return cfg


def config_to_dict(cfg: Config) -> dict:
    """``cfg`` as plain YAML-able data (tuples as lists), every key present."""
    return plain(cfg)


def dump_yaml(cfg: Config) -> str:
    """``cfg`` as YAML that ``load_config`` reads back to an equal Config."""
    return to_yaml(config_to_dict(cfg))


def config_reference() -> list[tuple[str, str, str, str]]:
    """(key path, type, default as YAML, meaning) of every config key, from the dataclasses."""
    return list(key_reference(Config))


def deep_merge(base: dict, extra: dict) -> dict:
    """``base`` with ``extra`` merged in, nested mappings key by key (neither is changed)."""
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def config_keys_markdown() -> str:
    """Every config key as a markdown table (key | default | meaning), for docs/configuration.md."""
    lines = ["| key | default | meaning |", "|---|---|---|"]
    for key, _type, default, doc in config_reference():
        meaning = doc.replace("``", "`").replace("|", "\\|")
        lines.append(f"| `{key}` | `{default}` | {meaning} |")
    return "\n".join(lines) + "\n"
