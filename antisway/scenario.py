"""Scenario files: what ``antisway run`` plays, and what counts as a pass.

A scenario is a YAML mapping::

    name: single_move               # letters, digits, _ and -; names the run directory
    duration_s: 4.0                 # sim time the run lasts, s
    targets:                        # sent to the controller when sim time reaches t (ascending)
      - {t: 0.5, position: [0.5, 0.0, 0.0]}         # m, inside the workspace
    disturbances:                   # optional; they reach the sim through its config
      - {t: 2.0, kind: push, impulse: [0.1, 0.0, 0.0]}        # N·s on the sphere
      - {t: 1.0, kind: wind, force: [1.0, 0, 0], gust_std: 0.2}  # N on the sphere, from t on
    initial_tilt_deg: [0.0, 5.0]    # optional: the pole rotated about world x and y, degrees
    initial_state: [...]            # optional instead: the 10 state values, SI
    config: ../hanging.yaml         # optional: a config file (relative to this file) whose
                                    # plant, controller and sim replace --config's (the bus
                                    # stays --config's), or a mapping merged over the config
    pass:                           # the run passes when every criterion holds
      max_sway_deg: 10.0            # peak sway over the run
      residual_sway_deg: 0.5        # peak sway over the last second; also the settling bound
      settle_time_s: 1.5            # from the last target (or push) to settled
      position_tolerance_m: 0.01    # settled = end-effector this close to the last target
      tracking_rmse_m: 0.05         # optional: end-effector vs reference

Every error names the file and the key path, like the config's:
``config/scenarios/x.yaml: targets[1].position = [2.0, 0.0, 0.0]: outside the workspace ...``.
``--set`` overrides apply over the scenario's config changes.

One file format, one module (a little over 350 lines): the scenario's types, its loader
and cross-value checks, and the effective config a run gets from it.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from difflib import get_close_matches
from pathlib import Path
from typing import Any, Literal

import numpy as np

from antisway.config import (
    Config,
    ConfigError,
    config_from_dict,
    config_to_dict,
    deep_merge,
    load_config,
    parse_yaml,
)
from antisway.config_schema import SchemaReader, plain, show
from antisway.rig import rig_of
from model import SWAY, SettingsError
from sim.plants import sim_plant

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Move:
    """Send the controller target ``position`` [x, y, z] m when sim time reaches ``t`` s."""

    t: float
    position: Vec3

    def __post_init__(self) -> None:
        if not self.t >= 0:
            raise SettingsError("t", self.t, "must be >= 0")


@dataclass(frozen=True)
class Disturbance:
    """A ``push`` (an ``impulse`` N·s on the sphere at ``t`` s) or ``wind`` (a ``force`` N
    on the sphere from ``t`` s on, plus a gust of ``gust_std`` N and ``gust_time_s`` s
    correlation time if given; unset gust values keep the config's)."""

    t: float
    kind: Literal["push", "wind"]
    impulse: Vec3 | None = None
    force: Vec3 | None = None
    gust_std: float | None = None
    gust_time_s: float | None = None

    def __post_init__(self) -> None:
        if not self.t >= 0:
            raise SettingsError("t", self.t, "must be >= 0")
        if self.kind == "push":
            if self.impulse is None:
                raise SettingsError("impulse", None, "must be given for a push")
            for name in ("force", "gust_std", "gust_time_s"):
                if getattr(self, name) is not None:
                    raise SettingsError(name, getattr(self, name), "is for wind, not for a push")
        else:
            if self.force is None:
                raise SettingsError("force", None, "must be given for wind")
            if self.impulse is not None:
                raise SettingsError("impulse", self.impulse, "is for a push, not for wind")


@dataclass(frozen=True)
class PassCriteria:
    """What a run must achieve.

    Attributes:
        max_sway_deg: peak sway angle over the run, degrees.
        residual_sway_deg: peak sway over the run's last second, degrees; also the sway
            bound of "settled".
        settle_time_s: longest time from the last target (or push, if later) until the
            end-effector stays within position_tolerance_m of the last target with the
            sway below residual_sway_deg, s.
        position_tolerance_m: see settle_time_s, m.
        tracking_rmse_m: optional bound on the end-effector's RMS distance from the
            reference, m.
    """

    max_sway_deg: float
    residual_sway_deg: float
    settle_time_s: float
    position_tolerance_m: float
    tracking_rmse_m: float | None = None

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not None and not value > 0:
                raise SettingsError(f.name, value, "must be > 0")


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file (see the module docstring for the keys).

    Attributes:
        source: the file it came from (names it in errors).
        config_file: a config file replacing --config's plant, controller and sim, or None.
        config_overrides: a mapping merged over the config (may be empty).
        criteria: the ``pass`` section.
    """

    source: str
    name: str
    duration_s: float
    targets: tuple[Move, ...]
    disturbances: tuple[Disturbance, ...]
    initial_state: tuple[float, ...] | None
    initial_tilt_deg: tuple[float, float] | None
    config_file: Path | None
    config_overrides: dict
    criteria: PassCriteria

    def to_dict(self) -> dict:
        """The scenario as plain data (the ``pass`` key as in the file), for metadata."""
        out = {
            "name": self.name,
            "duration_s": self.duration_s,
            "targets": [dataclasses.asdict(m) for m in self.targets],
            "disturbances": [
                {k: v for k, v in dataclasses.asdict(d).items() if v is not None}
                for d in self.disturbances
            ],
            "pass": dataclasses.asdict(self.criteria),
        }
        return plain(out)


# The top-level keys and their types (``pass`` and ``config`` are handled apart).
_FIELDS: dict[str, Any] = {
    "name": str,
    "duration_s": float,
    "targets": tuple[Move, ...],
    "disturbances": tuple[Disturbance, ...],
    "initial_state": tuple[float, ...] | None,
    "initial_tilt_deg": tuple[float, float] | None,
    "pass": PassCriteria,
}
_REQUIRED = ("name", "duration_s", "pass")
_KEYS = (*_FIELDS, "config")


def load_scenario(path: str | Path) -> Scenario:
    """The scenario in YAML file ``path``. Raises ConfigError (one line per problem)."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError([f"{source}: cannot read: {getattr(e, 'strerror', None) or e}"]) from None
    data = parse_yaml(text, source)
    if not isinstance(data, dict):
        raise ConfigError([f"{source}: the top level must be a mapping"])
    reader = SchemaReader(source)
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key not in _KEYS:
            near = get_close_matches(str(key), _KEYS, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            reader.errors.append(f"{source}: {key}: unknown key{hint}")
        elif key != "config":
            values[key] = reader.convert(_FIELDS[key], value, key)
    for key in _REQUIRED:
        if key not in data:
            reader.errors.append(f"{source}: {key}: missing required key")
    config_file, overrides = _config_entry(data.get("config"), Path(path), reader)
    if reader.errors:
        raise ConfigError(reader.errors)
    scenario = Scenario(
        source=source,
        name=values["name"],
        duration_s=values["duration_s"],
        targets=values.get("targets", ()),
        disturbances=values.get("disturbances", ()),
        initial_state=values.get("initial_state"),
        initial_tilt_deg=values.get("initial_tilt_deg"),
        config_file=config_file,
        config_overrides=overrides,
        criteria=values["pass"],
    )
    errors = _check(scenario, data)
    if errors:
        raise ConfigError(errors)
    return scenario


def _config_entry(value: Any, path: Path, reader: SchemaReader) -> tuple[Path | None, dict]:
    if value is None:
        return None, {}
    if isinstance(value, str):
        file = path.parent / value
        if not file.is_file():
            reader.errors.append(f"{path}: config = {value!r}: no such file ({file})")
        return file, {}
    if isinstance(value, dict):
        return None, value
    reader.errors.append(f"{path}: config: expected a config file name or a mapping")
    return None, {}


def _check(s: Scenario, data: dict) -> list[str]:
    """The checks that involve more than one value."""
    errors = []

    def error(key: str, value: Any, reason: str) -> None:
        errors.append(f"{s.source}: {key} = {show(value)}: {reason}")

    if not re.fullmatch(r"[A-Za-z0-9_-]+", s.name):
        error("name", s.name, "must match [A-Za-z0-9_-]+ (it names the run directory)")
    if not s.duration_s > 0:
        error("duration_s", s.duration_s, "must be > 0")
    for i, move in enumerate(s.targets):
        if move.t > s.duration_s:
            error(f"targets[{i}].t", move.t, f"after the end, duration_s = {s.duration_s}")
        if i and move.t <= s.targets[i - 1].t:
            error(f"targets[{i}].t", move.t, f"not after targets[{i - 1}].t = {s.targets[i - 1].t}")
    winds = 0
    for i, d in enumerate(s.disturbances):
        if d.t > s.duration_s:
            error(f"disturbances[{i}].t", d.t, f"after the end, duration_s = {s.duration_s}")
        winds += d.kind == "wind"
        if d.kind == "wind" and winds > 1:
            error(f"disturbances[{i}].kind", d.kind, "only one wind per scenario")
    if s.initial_state is not None:
        if len(s.initial_state) != 10:
            error("initial_state", s.initial_state, "must have 10 entries (DESIGN.md's order)")
        if s.initial_tilt_deg is not None:
            error("initial_tilt_deg", s.initial_tilt_deg, "give initial_state or this, not both")
    if s.initial_tilt_deg is not None and not all(abs(a) < 90 for a in s.initial_tilt_deg):
        error("initial_tilt_deg", s.initial_tilt_deg, "each angle must be in (-90, 90) degrees")
    return errors


def effective_config(
    s: Scenario, cfg: Config, overrides: tuple[str, ...], mode: str | None
) -> Config:
    """The config both nodes run with: ``cfg`` (from --config and --set), the scenario's
    config file or changes, its disturbances (``sim.impulses``, ``sim.wind``) and initial
    state (``sim.initial_state``), then ``overrides`` (--set) again so they win, and the
    pacing ``mode`` (None = keep ``sim.mode``); in lockstep the wall-clock timeouts are
    raised to :data:`LOCKSTEP_TIMEOUT_S`. Raises ConfigError naming the scenario."""
    if s.config_file is not None:
        data = config_to_dict(load_config(s.config_file))
        data["bus"] = config_to_dict(cfg)["bus"]
    else:
        data = config_to_dict(cfg)
    data = deep_merge(data, s.config_overrides)
    sim = data.setdefault("sim", {})
    if isinstance(sim, dict):
        pushes = [{"t": d.t, "impulse": list(d.impulse)} for d in s.disturbances if d.impulse]
        sim["impulses"] = [*sim.get("impulses", []), *pushes]
        for d in s.disturbances:
            if d.kind == "wind":
                wind = sim.setdefault("wind", {})
                wind.update(force=list(d.force), start_s=d.t)
                wind.update(
                    {k: getattr(d, k) for k in ("gust_std", "gust_time_s") if getattr(d, k)}
                )
    eff = config_from_dict(data, f"{s.source}: config", overrides)
    if s.initial_state is not None or s.initial_tilt_deg is not None:
        x0 = initial_state(s, eff)
        eff = dataclasses.replace(eff, sim=dataclasses.replace(eff.sim, initial_state=x0))
    if mode is not None:
        eff = dataclasses.replace(eff, sim=dataclasses.replace(eff.sim, mode=mode))
    if eff.sim.mode == "lockstep":
        eff = _wall_clock_limits_relaxed(eff)
    errors = _check_against(s, eff)
    if errors:
        raise ConfigError(errors)
    return eff


#: In lockstep, the sim's command timeout and the controller's state watchdog (both wall
#: clock) are raised to at least this, s: on a loaded machine a late answer would
#: otherwise bring in the safe action or a reference reset, and the run would no longer
#: be deterministic. For the same reason OSQP gets no wall-clock limit in lockstep.
LOCKSTEP_TIMEOUT_S = 2.0


def _wall_clock_limits_relaxed(cfg: Config) -> Config:
    """``cfg`` with the wall-clock timeouts raised to LOCKSTEP_TIMEOUT_S and no OSQP time limit."""
    sim = dataclasses.replace(
        cfg.sim, command_timeout_s=max(cfg.sim.command_timeout_s, LOCKSTEP_TIMEOUT_S)
    )
    ctl = dataclasses.replace(
        cfg.controller,
        state_timeout_s=max(cfg.controller.state_timeout_s, LOCKSTEP_TIMEOUT_S),
        solver=dataclasses.replace(cfg.controller.solver, time_limit_fraction=None),
    )
    return dataclasses.replace(cfg, sim=sim, controller=ctl)


def initial_state(s: Scenario, cfg: Config) -> tuple[float, ...]:
    """The scenario's initial state (10,): ``initial_state``, or the rig's start (the
    pole, or the crane's rope, at rest at the origin: antisway.rig) with the pole
    rotated by ``initial_tilt_deg`` (right-handed, about world x then world y)."""
    if s.initial_state is not None:
        return tuple(s.initial_state)
    ax, ay = np.radians(s.initial_tilt_deg)
    rig = rig_of(cfg.truth)
    rot_x = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    rot_y = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    x = rig.start_state()
    x[SWAY] = (rot_y @ rot_x @ rig.rest_pole())[:2]
    return tuple(float(v) for v in x)


def _check_against(s: Scenario, cfg: Config) -> list[str]:
    """The checks that need the effective config: workspace and initial state."""
    errors = []
    rig = rig_of(cfg.plant)
    limits = cfg.controller.limits
    lo, hi = (
        [round(float(v), 9) for v in rig.from_controller(box)]
        for box in (limits.workspace_min, limits.workspace_max)
    )
    frame = "" if not np.any(rig.origin) else ", here in the target frame"
    for i, move in enumerate(s.targets):
        outside = [
            f"{axis} = {v:.4g} not in [{a}, {b}]"
            for axis, v, a, b in zip("xyz", move.position, lo, hi, strict=True)
            if not a <= v <= b
        ]
        if outside:
            errors.append(
                f"{s.source}: targets[{i}].position = {show(move.position)}: outside the "
                f"controller's workspace (controller.limits.workspace_min/max{frame}): "
                + ", ".join(outside)
            )
    if s.initial_state is not None or s.initial_tilt_deg is not None:
        x0 = np.asarray(cfg.sim.initial_state)
        fault = sim_plant(cfg.truth, math.radians(cfg.sim.fault_angle_deg)).fault_of(x0, 0.0)
        if fault is not None:
            key = "initial_state" if s.initial_state is not None else "initial_tilt_deg"
            errors.append(f"{s.source}: {key}: not a valid start: {fault.reason}")
    return errors
