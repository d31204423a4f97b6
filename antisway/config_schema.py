"""Plain YAML data ↔ frozen settings dataclasses, by reflection on their type hints.

It holds what the config (:mod:`antisway.config`) and the scenario files
(:mod:`antisway.scenario`) share and what knows nothing of either: the YAML reader and
writer, :class:`SchemaReader` (plain data → dataclass instances, every error collected
with its key path), and the key reference docs/configuration.md's table is generated from
(types and defaults from the hints, meanings from the ``Attributes:`` docstrings). It is
apart from ``config.py`` so that the config there reads as a list of settings, not as
machinery.

A settings type refuses a value by raising :class:`model.SettingsError` (field, value,
reason); the reader prefixes the field with its key path and never reads the reason's
words. Any other ``ValueError`` from a type is reported at the type's own key path.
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
from collections.abc import Iterator, Sequence
from dataclasses import MISSING, fields
from difflib import get_close_matches
from typing import Any, Literal

import yaml

from model import SettingsError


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


def to_yaml(data: Any) -> str:
    """Plain ``data`` as YAML, key order kept, lists of scalars on one line."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False)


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


#: What :class:`SchemaReader` returns for a value that failed (its error is recorded).
INVALID: Any = object()


class SchemaReader:
    """Reads plain data into settings dataclasses bottom-up, collecting every error.

    Each error is ``where: key.path = value: reason``, ``where`` being ``source`` or
    ``--set`` for a value an override gave.
    """

    def __init__(self, source: str, overrides: Sequence[str] = ()) -> None:
        self.source = source
        self.overrides = list(overrides)
        self.override_paths: list[str] = []
        self.errors: list[str] = []

    def read(self, cls: type, data: Any) -> Any:
        """An instance of dataclass ``cls`` from mapping ``data`` with the overrides
        applied, or :data:`INVALID` (see :attr:`errors`). ConfigError at once if ``data``
        is not a mapping."""
        if not isinstance(data, dict):
            raise ConfigError(
                [f"{self.source}: the top level must be a mapping (got {show(data)})"]
            )
        data = copy.deepcopy(data)
        for text in self.overrides:
            self._override(data, text)
        return self.build(cls, data, "")

    def raise_errors(self) -> None:
        """ConfigError with every error recorded, if there is one."""
        if self.errors:
            raise ConfigError(self.errors)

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

    def error(self, path: str, value: Any, reason: str, section: str | None = None) -> None:
        """Record that ``value`` at key ``path`` is wrong (INVALID: do not show it); it is
        the override's if an override set ``section`` (default: ``path``) or inside it."""
        touched = section if section is not None else path
        by_override = any(
            o == touched
            or o.startswith(touched + ".")
            or re.match(re.escape(o) + r"[.\[]", touched)
            for o in self.override_paths
        )
        shown = "" if value is INVALID else f" = {show(value)}"
        self.errors.append(f"{'--set' if by_override else self.source}: {path}{shown}: {reason}")

    def build(self, cls: type, data: Any, path: str) -> Any:
        """Dataclass ``cls`` from mapping ``data`` at key ``path``, or INVALID."""
        if not isinstance(data, dict):
            self.error(path, data, "expected a mapping")
            return INVALID
        before = len(self.errors)
        hints, names = _hints(cls), [f.name for f in fields(cls)]
        kwargs = {}
        for key, value in data.items():
            sub = f"{path}.{key}" if path else str(key)
            if key in names:
                kwargs[key] = self.convert(hints[key], value, sub)
            else:
                near = get_close_matches(str(key), names, n=1)
                self.error(
                    sub, INVALID, "unknown key" + (f" (did you mean {near[0]!r}?)" if near else "")
                )
        for f in fields(cls):
            if f.name not in data and f.default is MISSING and f.default_factory is MISSING:
                self.error(f"{path}.{f.name}" if path else f.name, INVALID, "missing required key")
        if len(self.errors) > before:
            return INVALID
        try:
            return cls(**kwargs)
        except SettingsError as e:
            key = f"{path}.{e.field}" if path else e.field
            self.error(key, e.value, e.reason, section=path or key)
        except ValueError as e:  # not a settings type's own check: no field to name
            self.error(path or "(config)", INVALID, str(e))
        return INVALID

    def convert(self, tp: Any, value: Any, path: str, expected: Any = None) -> Any:
        """``value`` (plain data at key ``path``) as type ``tp``, or INVALID."""
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if dataclasses.is_dataclass(tp):
            return self.build(tp, value, path)
        if origin in (types.UnionType, typing.Union) and tagged_members(tp):
            return self._build_tagged(tagged_members(tp), value, path)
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
                return INVALID if any(v is INVALID for v in converted) else tuple(converted)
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
        self.error(path, value, f"expected {describe(expected or tp)}")
        return INVALID

    def _build_tagged(self, members: tuple[type, ...], data: Any, path: str) -> Any:
        """One of the dataclasses ``members`` from mapping ``data`` at ``path``: the one
        whose tag (:func:`tag_of`) takes the mapping's tag value (absent: the first
        member's default), or INVALID."""
        if not isinstance(data, dict):
            self.error(path, data, "expected a mapping")
            return INVALID
        tag = tag_of(members)
        value = data.get(tag, _default(members[0], tag))
        chosen = next((m for m in members if value in _tag_values(m, tag)), None)
        if chosen is None:
            allowed = [v for m in members for v in _tag_values(m, tag)]
            self.error(f"{path}.{tag}", value, "expected one of " + ", ".join(map(repr, allowed)))
            return INVALID
        own = {f.name for f in fields(chosen)}
        foreign = []
        for key in data:
            other = next((m for m in members if key in {f.name for f in fields(m)}), None)
            if key not in own and other is not None:
                foreign.append(key)
                self.error(
                    f"{path}.{key}",
                    INVALID,
                    f"a key of {tag} {_tag_values(other, tag)[0]!r}, not of {tag} {value!r}",
                )
        result = self.build(chosen, {k: v for k, v in data.items() if k not in foreign}, path)
        return INVALID if foreign else result


def tagged_members(tp: Any) -> tuple[type, ...]:
    """The dataclasses of a union of several (a tagged union: each has the same
    ``Literal`` field, its tag, :func:`tag_of`); () for any other type."""
    if typing.get_origin(tp) not in (types.UnionType, typing.Union):
        return ()
    members = typing.get_args(tp)
    if len(members) < 2 or not all(dataclasses.is_dataclass(m) for m in members):
        return ()
    return members


def tag_of(members: tuple[type, ...]) -> str:
    """The field that tells a tagged union's members apart: the first field of the first
    member that every member has as a ``Literal`` with a default."""
    for f in fields(members[0]):
        if all(_tag_values(m, f.name) for m in members):
            return f.name
    raise TypeError(f"no Literal field tells {[m.__name__ for m in members]} apart")


def _tag_values(cls: type, name: str) -> tuple[Any, ...]:
    """The values of ``cls``'s ``Literal`` field ``name`` (with a default); () if none."""
    tp = _hints(cls).get(name)
    has_default = any(f.name == name and f.default is not MISSING for f in fields(cls))
    return typing.get_args(tp) if typing.get_origin(tp) is Literal and has_default else ()


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _default(cls: type, name: str) -> Any:
    f = next(f for f in fields(cls) if f.name == name)
    return f.default_factory() if f.default_factory is not MISSING else f.default


def describe(tp: Any) -> str:
    """The YAML form a type takes, in words: 'a number', 'a list of 3 numbers', ..."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if dataclasses.is_dataclass(tp) or tagged_members(tp):
        return "a mapping"
    if origin in (types.UnionType, typing.Union):
        return f"{describe(next(a for a in args if a is not type(None)))} or null"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple:
        count = "" if args[-1] is Ellipsis else f"{len(args)} "
        noun = {float: "numbers", int: "integers", str: "strings"}.get(args[0], "mappings")
        return f"a list of {count}{noun}"
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}[tp]


def plain(value: Any) -> Any:
    """``value`` as plain YAML-able data: dataclasses as mappings, tuples as lists."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if dataclasses.is_dataclass(value):
        return plain(dataclasses.asdict(value))
    return value


def show(value: Any) -> str:
    """``value`` as the errors show it: compact JSON of its plain form."""
    return json.dumps(plain(value), default=str, ensure_ascii=False)


def key_reference(cls: type, prefix: str = "") -> Iterator[tuple[str, str, str, str]]:
    """(key path, type in words, default as JSON, meaning) of every leaf key of ``cls``."""
    docs, hints = _attribute_docs(cls), _hints(cls)
    for f in fields(cls):
        tp, path = hints[f.name], f"{prefix}{f.name}"
        if dataclasses.is_dataclass(tp):
            yield from key_reference(tp, path + ".")
            continue
        if tagged_members(tp):
            yield from _tagged_reference(tagged_members(tp), path + ".")
            continue
        element = typing.get_args(tp)[0] if typing.get_origin(tp) is tuple else None
        doc = docs.get(f.name) or (
            _summary(element) if dataclasses.is_dataclass(element) else _summary(cls)
        )
        yield path, describe(tp), show(_default(cls, f.name)), doc


def _tagged_reference(
    members: tuple[type, ...], prefix: str
) -> Iterator[tuple[str, str, str, str]]:
    """The key rows of a tagged union: the first member's keys with their defaults (what
    the config is without its tag), the tag's row taking every member's values and
    listing each other member's keys, with their defaults, in its meaning (so that every
    key has one row and the rows' defaults are the default config's)."""
    tag, (first, *others) = tag_of(members), members
    values = [v for m in members for v in _tag_values(m, tag)]
    for path, kind, default, doc in key_reference(first, prefix):
        if path == f"{prefix}{tag}":
            kind = describe(Literal[tuple(values)])
            for other in others:
                rows = [row for row in key_reference(other, prefix) if row[0] != path]
                keys = "; ".join(
                    f"`{key.removeprefix(prefix)}` ({value}): {text.rstrip('.')}"
                    for key, _kind, value, text in rows
                )
                doc += f" {_attribute_docs(other).get(tag, '')} Its keys (defaults): {keys}."
        yield path, kind, default, doc


def _summary(cls: type) -> str:
    return " ".join(inspect.cleandoc(cls.__doc__ or "").split("\n\n")[0].split())


def _attribute_docs(cls: type) -> dict[str, str]:
    """Attribute name → text, from the docstring's ``Attributes:`` section (Google style)."""
    inherited: dict[str, str] = {}
    for base in cls.__mro__[1:]:
        if dataclasses.is_dataclass(base):
            inherited = _attribute_docs(base) | inherited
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
    return inherited | docs
