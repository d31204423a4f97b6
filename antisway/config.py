"""The configuration: one YAML file plus ``--set`` overrides → one validated, frozen ``Config``.

Defaults live in the settings dataclasses (``model.PlantParams``, ``controller.ControllerSettings``,
``sim.SimSettings``, ``BusSettings`` below); a YAML file only overrides them. Every error names
its source, the dotted key path, the value and the reason, e.g.
``config/x.yaml: controller.horizon = 0: must be >= 1``.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import inspect
import json
import re
import sys
import types
import typing
from collections.abc import Sequence
from dataclasses import MISSING, dataclass, field, fields
from difflib import get_close_matches
from pathlib import Path
from typing import Any, Literal

import yaml

from controller import ControllerSettings
from model import PlantParams
from sim import SimSettings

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
            raise ValueError(f"user must match [A-Za-z0-9_.-]+ (got {self.user!r})")


@dataclass(frozen=True)
class Credentials:
    """Who each process is to an authenticating router (None = no login).

    Attributes:
        sim: the sim node's login.
        controller: the controller node's login.
        tools: the login of ``echo``, ``target``, ``record`` and ``run``'s own session.
    """

    sim: Credential | None = None
    controller: Credential | None = None
    tools: Credential | None = None


@dataclass(frozen=True)
class RouterSettings:
    """``antisway router``: the site's Zenoh router (``bus.topology = router``).

    Attributes:
        users_file: the ``usrpwd`` dictionary, one ``user:password`` a line; relative to
            the YAML file; null = no authentication.
        zenoh_config: a raw Zenoh JSON5 config for the router only (access control,
            TLS), merged under ours; relative to the YAML file; null = none.
    """

    users_file: str | None = None
    zenoh_config: str | None = None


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
            raise ValueError(f"receive must be 'callback' or 'spin' (got {self.receive!r})")
        if not re.fullmatch(r"[A-Za-z0-9_-]+", self.rig):
            raise ValueError(f"rig must match [A-Za-z0-9_-]+ (got {self.rig!r})")
        if self.mode not in ("peer", "client"):
            raise ValueError(f"mode must be 'peer' or 'client' (got {self.mode!r})")
        if self.topology == "router" and self.mode != "client":
            raise ValueError(
                f"mode must be 'client' with topology 'router' (got {self.mode!r}): the "
                "router enforces access control only on its clients' links"
            )
        for name in ("listen", "connect"):
            for endpoint in getattr(self, name):
                if not _ENDPOINT.fullmatch(endpoint):
                    raise ValueError(f"{name} endpoint {endpoint!r} is not like 'tcp/HOST:PORT'")


#: The bus keys that hold file paths, resolved against the YAML file's folder on load.
_BUS_PATHS = (
    ("credentials", "sim", "password_file"),
    ("credentials", "controller", "password_file"),
    ("credentials", "tools", "password_file"),
    ("router", "users_file"),
    ("router", "zenoh_config"),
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
    """Everything a rig needs: the plant model, the controller, the simulator, the bus."""

    plant: PlantParams = field(default_factory=PlantParams)
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    sim: SimSettings = field(default_factory=SimSettings)
    bus: BusSettings = field(default_factory=BusSettings)

    def __post_init__(self) -> None:
        try:
            self.truth  # noqa: B018 — validates the overridden plant
        except ValueError as e:
            raise ValueError(f"sim.plant.{e}") from None
        weight = self.plant.total_mass * self.plant.g  # u_z must be able to hold it
        low, high = self.controller.limits.force_min[2], self.controller.limits.force_max[2]
        if not low < weight:
            raise ValueError(
                f"controller.limits.force_min[z] = {low} must be below the weight "
                f"(m_e+m_s) g = {weight:.4g} N"
            )
        if not weight < high:
            raise ValueError(
                f"controller.limits.force_max[z] = {high} must be above the weight "
                f"(m_e+m_s) g = {weight:.4g} N"
            )

    @property
    def truth(self) -> PlantParams:
        """The simulated plant: ``plant`` with ``sim.plant``'s overrides (model mismatch)."""
        return self.sim.plant.apply(self.plant)

    @property
    def sim_travel(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The sim's end stops (min, max), m per axis: ``sim.travel_min``/``travel_max``,
        or the controller's workspace widened by ``sim.travel_margin``."""
        limits, margin = self.controller.limits, self.sim.travel_margin
        low = self.sim.travel_min or tuple(v - margin for v in limits.workspace_min)
        high = self.sim.travel_max or tuple(v + margin for v in limits.workspace_max)
        return low, high

    @property
    def sim_dt(self) -> float:
        """The simulator's step, s: 1/sim.rate_hz, or controller.dt if that is unset."""
        return 1.0 / self.sim.rate_hz if self.sim.rate_hz is not None else self.controller.dt


class ConfigError(ValueError):
    """Invalid configuration; ``errors`` holds one message per problem found."""

    def __init__(self, errors: Sequence[str]) -> None:
        self.errors = list(errors)
        super().__init__("\n".join(self.errors))


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` (YAML 1.2) as a float; YAML 1.1 makes it a string."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


class _Dumper(yaml.SafeDumper):
    """SafeDumper that writes lists of scalars on one line (``[0.0, 0.0, 9.81]``)."""


_Dumper.add_representer(
    list,
    lambda dumper, data: dumper.represent_sequence(
        "tag:yaml.org,2002:seq", data, flow_style=not any(isinstance(v, dict) for v in data)
    ),
)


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
    return Builder(source, overrides).config(data)


def config_from_dict(data: dict, source: str) -> Config:
    """The config a parsed YAML mapping describes; ``source`` names it in errors."""
    return Builder(source, ()).config(data)


def config_to_dict(cfg: Config) -> dict:
    """``cfg`` as plain YAML-able data (tuples as lists), every key present."""
    return _plain(cfg)


def dump_yaml(cfg: Config) -> str:
    """``cfg`` as YAML that ``load_config`` reads back to an equal Config."""
    return yaml.dump(config_to_dict(cfg), Dumper=_Dumper, sort_keys=False)


def config_reference() -> list[tuple[str, str, str, str]]:
    """(key path, type, default as YAML, meaning) of every config key, from the dataclasses."""
    return list(_reference(Config, ""))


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
    """Every config key as a markdown table (key | default | meaning), for the README."""
    lines = ["| key | default | meaning |", "|---|---|---|"]
    for key, _type, default, doc in config_reference():
        meaning = doc.replace("``", "`").replace("|", "\\|")
        lines.append(f"| `{key}` | `{default}` | {meaning} |")
    return "\n".join(lines) + "\n"


#: A config or scenario deeper or larger than this is refused (a recursive YAML alias
#: is infinitely deep; an alias bomb is huge).
MAX_DEPTH, MAX_VALUES = 64, 100_000


def parse_yaml(text: str, source: str) -> Any:
    """The data of YAML ``text``; ConfigError naming ``source`` for malformed YAML and
    for data nested deeper than :data:`MAX_DEPTH` or with more than :data:`MAX_VALUES`."""
    try:
        data = yaml.load(text, _Loader)
    except RecursionError:
        raise ConfigError([f"{source}: malformed YAML: nested too deeply"]) from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        raise ConfigError([f"{source}: malformed YAML: {e}"]) from None
    except yaml.YAMLError as e:
        mark, problem = getattr(e, "problem_mark", None), getattr(e, "problem", None) or str(e)
        where = f":{mark.line + 1}:{mark.column + 1}" if mark else ""
        context = getattr(e, "context", None)
        if context and e.context_mark:
            problem += f" ({context} at line {e.context_mark.line + 1})"
        raise ConfigError([f"{source}{where}: malformed YAML: {problem}"]) from None
    _check_shape(data, source)
    return {} if data is None else data


def _check_shape(data: Any, source: str) -> None:
    """ConfigError if ``data`` nests deeper than MAX_DEPTH or holds over MAX_VALUES values."""
    stack, count = [(data, 0)], 0
    while stack:
        node, depth = stack.pop()
        count += 1
        if depth > MAX_DEPTH:
            raise ConfigError([f"{source}: nested more than {MAX_DEPTH} levels deep"])
        if count > MAX_VALUES:
            raise ConfigError([f"{source}: more than {MAX_VALUES} values"])
        if isinstance(node, dict):
            stack.extend((v, depth + 1) for v in [*node.keys(), *node.values()])
        elif isinstance(node, list):
            stack.extend((v, depth + 1) for v in node)


_BAD = object()  # a value that failed validation (its error is already recorded)


class Builder:
    """Builds a Config from data bottom-up, collecting every error with its key path."""

    def __init__(self, source: str, overrides: Sequence[str]) -> None:
        self.source = source
        self.overrides = list(overrides)
        self.override_paths: list[str] = []
        self.errors: list[str] = []

    def config(self, data: Any) -> Config:
        if not isinstance(data, dict):
            raise ConfigError(
                [f"{self.source}: the top level must be a mapping (got {_show(data)})"]
            )
        data = copy.deepcopy(data)
        for text in self.overrides:
            self._override(data, text)
        cfg = self._build(Config, data, "")
        if cfg is not _BAD:
            for *parents, name in (("zenoh_config",), *_BUS_PATHS):
                node: Any = cfg.bus
                for part in parents:
                    node = getattr(node, part)
                value = getattr(node, name) if node is not None else None
                if value is not None and not Path(value).is_file():
                    self._error(".".join(("bus", *parents, name)), value, "no such file")
        if self.errors:
            raise ConfigError(self.errors)
        return cfg

    def _override(self, data: dict, text: str) -> None:
        key, sep, raw = text.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts):
            self.errors.append(f"--set {text!r}: expected KEY.PATH=VALUE")
            return
        try:
            value = yaml.load(raw, _Loader)
        except yaml.YAMLError:
            self.errors.append(f"--set {text!r}: the value is not valid YAML")
            return
        node = data
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        node[parts[-1]] = value
        self.override_paths.append(".".join(parts))

    def _error(self, path: str, value: Any, reason: str, section: str | None = None) -> None:
        touched = section if section is not None else path
        by_override = any(
            o == touched
            or o.startswith(touched + ".")
            or re.match(re.escape(o) + r"[.\[]", touched)
            for o in self.override_paths
        )
        shown = "" if value is _BAD else f" = {_show(value)}"
        self.errors.append(f"{'--set' if by_override else self.source}: {path}{shown}: {reason}")

    def _build(self, cls: type, data: Any, path: str) -> Any:
        if not isinstance(data, dict):
            self._error(path, data, "expected a mapping")
            return _BAD
        before = len(self.errors)
        hints, names = _hints(cls), [f.name for f in fields(cls)]
        kwargs = {}
        for key, value in data.items():
            sub = f"{path}.{key}" if path else str(key)
            if key in names:
                kwargs[key] = self.convert(hints[key], value, sub)
            else:
                near = get_close_matches(str(key), names, n=1)
                self._error(
                    sub, _BAD, "unknown key" + (f" (did you mean {near[0]!r}?)" if near else "")
                )
        for f in fields(cls):
            if f.name not in data and f.default is MISSING and f.default_factory is MISSING:
                self._error(f"{path}.{f.name}" if path else f.name, _BAD, "missing required key")
        if len(self.errors) > before:
            return _BAD
        try:
            return cls(**kwargs)
        except ValueError as e:
            self._construction_error(cls, path, kwargs, str(e))
            return _BAD

    def _construction_error(self, cls: type, path: str, kwargs: dict, message: str) -> None:
        """Maps a dataclass's ``__post_init__`` message ("name must be ...") to its key path."""
        first = message.split(" ", 1)[0]
        dotted = re.sub(r"\[.*\]$", "", first).split(".")
        if dotted[0] not in {f.name for f in fields(cls)}:
            self._error(path or "(config)", _BAD, message)
            return
        value: Any = kwargs.get(dotted[0], _default(cls, dotted[0]))
        for name in dotted[1:]:
            value = getattr(value, name)
        if first == ".".join(dotted):  # "name must be ..." → "must be ..."
            message = re.sub(r" \(got .*\)$", "", message.split(" ", 1)[1])
        key = ".".join(([path] if path else []) + dotted)
        self._error(key, _plain(value), message, section=path or key)

    def convert(self, tp: Any, value: Any, path: str, expected: Any = None) -> Any:
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if dataclasses.is_dataclass(tp):
            return self._build(tp, value, path)
        if origin in (types.UnionType, typing.Union):  # X | None
            (inner,) = [a for a in args if a is not type(None)]
            return None if value is None else self.convert(inner, value, path, tp)
        if origin is tuple and isinstance(value, list | tuple):
            items = args[:1] * len(value) if args[-1] is Ellipsis else args
            if len(items) == len(value):
                converted = [
                    self.convert(t, v, f"{path}[{i}]")
                    for i, (t, v) in enumerate(zip(items, value, strict=True))
                ]
                return _BAD if any(v is _BAD for v in converted) else tuple(converted)
        elif origin is Literal and isinstance(value, str) and value in args:
            return value
        elif tp is float and _is_number(value) and abs(value) <= sys.float_info.max:  # no NaN, inf
            return float(value)
        elif tp is int and isinstance(value, int) and not isinstance(value, bool):
            return value
        elif tp is str and isinstance(value, str):
            return value
        elif tp is bool and isinstance(value, bool):
            return value
        self._error(path, value, f"expected {_describe(expected or tp)}")
        return _BAD


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _default(cls: type, name: str) -> Any:
    f = next(f for f in fields(cls) if f.name == name)
    return f.default_factory() if f.default_factory is not MISSING else f.default


def _describe(tp: Any) -> str:
    """The YAML form a type takes, in words: 'a number', 'a list of 3 numbers', ..."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    if origin in (types.UnionType, typing.Union):
        return f"{_describe(next(a for a in args if a is not type(None)))} or null"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple:
        count = "" if args[-1] is Ellipsis else f"{len(args)} "
        noun = {float: "numbers", int: "integers", str: "strings"}.get(args[0], "mappings")
        return f"a list of {count}{noun}"
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}[tp]


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if dataclasses.is_dataclass(value):
        return _plain(dataclasses.asdict(value))
    return value


def _show(value: Any) -> str:
    return json.dumps(_plain(value), default=str, ensure_ascii=False)


def _reference(cls: type, prefix: str) -> typing.Iterator[tuple[str, str, str, str]]:
    docs, hints = _attribute_docs(cls), _hints(cls)
    for f in fields(cls):
        tp, path = hints[f.name], f"{prefix}{f.name}"
        if dataclasses.is_dataclass(tp):
            yield from _reference(tp, path + ".")
            continue
        element = typing.get_args(tp)[0] if typing.get_origin(tp) is tuple else None
        doc = docs.get(f.name) or (
            _summary(element) if dataclasses.is_dataclass(element) else _summary(cls)
        )
        yield path, _describe(tp), _show(_default(cls, f.name)), doc


def _summary(cls: type) -> str:
    return " ".join(inspect.cleandoc(cls.__doc__ or "").split("\n\n")[0].split())


def _attribute_docs(cls: type) -> dict[str, str]:
    """Attribute name → text, from the docstring's ``Attributes:`` section (Google style)."""
    doc = inspect.cleandoc(cls.__doc__ or "")
    entries: list[list[str]] = []
    for line in doc.partition("Attributes:")[2].splitlines():
        if m := re.match(r" {4}(\w+(?:, \w+)*): (.*)", line):
            entries.append([m[1], m[2]])
        elif line.startswith(" " * 5) and entries:
            entries[-1][1] += " " + line.strip()
    names = "|".join(f.name for f in fields(cls))
    docs = {}
    for keys, text in entries:
        # "velocity: m/s. acceleration: m/s²." documents several attributes in one entry
        parts = re.split(rf"(?<=\.)\s+({names}): ", text)
        for key in keys.split(", "):
            docs[key] = parts[0]
        docs.update(zip(parts[1::2], parts[2::2], strict=True))
    return docs
