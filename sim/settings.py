"""The simulator's settings: defaults live here, YAML files only override them.

Every type checks its own values and refuses one with a :class:`model.SettingsError`
(field, value, reason), as the controller's settings do.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Literal

from model import PlantParams, SettingsError
from model.sensors import Sensors

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class PlantOverrides:
    """Values that make the simulated truth differ from ``plant`` (None = same)."""

    m_e: float | None = None
    m_s: float | None = None
    l: float | None = None  # noqa: E741
    g: float | None = None

    def apply(self, params: PlantParams) -> PlantParams:
        """``params`` with every set override applied (validated by PlantParams)."""
        changes = {f.name: getattr(self, f.name) for f in fields(self)}
        return replace(params, **{k: v for k, v in changes.items() if v is not None})


@dataclass(frozen=True)
class ActuatorSettings:
    """The end-effector's drive.

    Attributes:
        force_min, force_max: per-axis saturation of the applied force, N.
        lag_s: first-order lag time constant, s (0 = none).
        delay_s: transport delay, s (0 = none).
    """

    force_min: Vec3 = (-60.0, -60.0, -20.0)
    force_max: Vec3 = (60.0, 60.0, 80.0)
    lag_s: float = 0.0
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        for axis, lo, hi in zip("xyz", self.force_min, self.force_max, strict=True):
            if not lo < hi:
                raise SettingsError(
                    "force_min",
                    self.force_min,
                    f"must be below force_max on every axis ({axis}: {lo} >= {hi})",
                )
        for name in ("lag_s", "delay_s"):
            if not getattr(self, name) >= 0:
                raise SettingsError(name, getattr(self, name), "must be >= 0")


@dataclass(frozen=True)
class Impulse:
    """An impulse on the sphere: ``impulse`` N·s (world frame) at time ``t`` s."""

    t: float
    impulse: Vec3


@dataclass(frozen=True)
class WindSettings:
    """A force on the sphere: constant ``force`` N plus, if ``gust_std`` > 0, a
    seeded Ornstein-Uhlenbeck gust of that standard deviation (N) and correlation
    time ``gust_time_s``, from ``start_s`` on."""

    force: Vec3 = (0.0, 0.0, 0.0)
    gust_std: float = 0.0
    gust_time_s: float = 1.0
    start_s: float = 0.0

    def __post_init__(self) -> None:
        if not self.gust_std >= 0:
            raise SettingsError("gust_std", self.gust_std, "must be >= 0")
        if not self.gust_time_s > 0:
            raise SettingsError("gust_time_s", self.gust_time_s, "must be > 0")


@dataclass(frozen=True)
class NoiseSettings:
    """Seeded Gaussian noise on the plant (the sensors' is theirs: ``sensors``).

    Attributes:
        force: added to the applied force, N, per axis (standard deviation).
    """

    force: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LinkSettings:
    """Faults of the command link, on purpose (seeded by ``seed``).

    Attributes:
        drop: share of the commands dropped on arrival, in [0, 1).
        delay_s: delay added to every command before the plant sees it, s (realtime:
            wall clock; lockstep: rounded to whole steps).
    """

    drop: float = 0.0
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.drop < 1:
            raise SettingsError("drop", self.drop, "must be in [0, 1)")
        if not self.delay_s >= 0:
            raise SettingsError("delay_s", self.delay_s, "must be >= 0")


@dataclass(frozen=True)
class HoldSettings:
    """The inverted pole's safe action: the rig's own LQR that holds it upright at rest
    (sim/safe_action.py), weighted by Bryson's rule: each value is the deviation that
    costs as much as each other one, Q = diag(1/position², 1/velocity², 1/(l·sin sway)²)
    on the end-effector's position and velocity and the sphere's offset (its rate
    unweighted), R = I/force². The defaults favour a gentle stop over a quick return to
    the hold point: cut anywhere in the single move (up to 1.2 m/s), the pole never
    leans further than at the cut, 1° more behind 25 ms of drive lag; with position
    weighted 0.05 m it falls behind that lag or 20 ms of delay.

    Attributes:
        position: the hold's end-effector distance from the hold point of unit cost, m.
        velocity: the hold's end-effector speed of unit cost, m/s.
        sway_deg: the hold's sway angle of unit cost, degrees.
        force: the hold's force beyond gravity compensation of unit cost, N.
    """

    position: float = 0.1
    velocity: float = 0.15
    sway_deg: float = 1.0
    force: float = 10.0

    def __post_init__(self) -> None:
        for name in ("position", "velocity", "force"):
            if not getattr(self, name) > 0:
                raise SettingsError(name, getattr(self, name), "must be > 0")
        if not 0 < self.sway_deg < 90:
            raise SettingsError("sway_deg", self.sway_deg, "must be in (0, 90) degrees")


@dataclass(frozen=True)
class SimSettings:
    """Everything the simulator needs besides the plant.

    Attributes:
        mode: ``realtime`` (wall-clock paced) or ``lockstep`` (waits for each command).
        rate_hz: state publication and step rate, Hz; None = one step per controller.dt.
        substeps: RK4 substeps per step.
        plant: overrides of ``plant`` for the simulated truth (model mismatch).
        initial_state: the state at t = 0 (10 floats, DESIGN.md's order); None = at
            rest at the origin, pole vertical.
        fault_angle_deg: a sway beyond this is a fall: the sim stops integrating, degrees.
        command_timeout_s: no fresh command for this long → the safe action, s.
        brake_gain: the hanging load's safe action's velocity feedback, N·s/m (it holds
            gravity compensation and brakes the end-effector).
        hold: the inverted pole's safe action (an LQR that holds it upright).
        status_hz: how often the sim node publishes its status, Hz.
        seed: seeds every random process; the same seed gives the same run.
        travel_min, travel_max: the end stops of the end-effector's rails, m per axis:
            reaching one is a ``travel_limit`` fault; None = the controller's workspace
            widened by ``travel_margin`` (set by the shell; the bare Simulator then
            has no end stops).
        travel_margin: how far beyond the controller's workspace the default end
            stops sit, m.
        link: faults of the command link (drops, delay).
        sensors: the simulated rig's sensors when they differ from the ``sensors`` the
            controller is told of (a datasheet that is wrong); None = the same.
    """

    mode: Literal["realtime", "lockstep"] = "realtime"
    rate_hz: float | None = None
    substeps: int = 10
    plant: PlantOverrides = field(default_factory=PlantOverrides)
    actuator: ActuatorSettings = field(default_factory=ActuatorSettings)
    impulses: tuple[Impulse, ...] = ()
    wind: WindSettings = field(default_factory=WindSettings)
    noise: NoiseSettings = field(default_factory=NoiseSettings)
    initial_state: tuple[float, ...] | None = None
    fault_angle_deg: float = 60.0
    command_timeout_s: float = 0.1
    brake_gain: float = 20.0
    hold: HoldSettings = field(default_factory=HoldSettings)
    status_hz: float = 5.0
    seed: int = 0
    travel_min: Vec3 | None = None
    travel_max: Vec3 | None = None
    travel_margin: float = 0.25
    link: LinkSettings = field(default_factory=LinkSettings)
    sensors: Sensors | None = None

    def __post_init__(self) -> None:
        if self.rate_hz is not None and not self.rate_hz > 0:
            raise SettingsError("rate_hz", self.rate_hz, "must be > 0")
        if not self.substeps >= 1:
            raise SettingsError("substeps", self.substeps, "must be >= 1")
        if self.initial_state is not None and len(self.initial_state) != 10:
            raise SettingsError(
                "initial_state",
                self.initial_state,
                f"must have 10 entries, not {len(self.initial_state)}",
            )
        if not 0 < self.fault_angle_deg < 90:
            raise SettingsError(
                "fault_angle_deg", self.fault_angle_deg, "must be in (0, 90) degrees"
            )
        for name in ("command_timeout_s", "status_hz"):
            if not getattr(self, name) > 0:
                raise SettingsError(name, getattr(self, name), "must be > 0")
        if not self.brake_gain >= 0:
            raise SettingsError("brake_gain", self.brake_gain, "must be >= 0")
        if not self.travel_margin >= 0:
            raise SettingsError("travel_margin", self.travel_margin, "must be >= 0")
        if self.travel_min is not None and self.travel_max is not None:
            for axis, lo, hi in zip("xyz", self.travel_min, self.travel_max, strict=True):
                if not lo < hi:
                    raise SettingsError(
                        "travel_min",
                        self.travel_min,
                        f"must be below travel_max on every axis ({axis}: {lo} >= {hi})",
                    )
