"""The simulator's settings: defaults live here, YAML files only override them.

Every type checks its own values and refuses one with a :class:`model.SettingsError`
(field, value, reason), as the controller's settings do.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Literal

from model import PlantParams, SettingsError
from model.hoist import HoistParams
from model.sensors import Sensors

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class PlantOverrides:
    """Values that make the simulated truth differ from ``plant`` (None = same)."""

    m_e: float | None = None
    m_s: float | None = None
    l: float | None = None  # noqa: E741
    g: float | None = None

    def apply(self, params: PlantParams | HoistParams) -> PlantParams | HoistParams:
        """``params`` with every set override applied (validated by the params type); a
        SettingsError for an override the plant does not have (a hoisting crane has no
        ``m_e`` or ``l``)."""
        changes = {f.name: getattr(self, f.name) for f in fields(self)}
        changes = {k: v for k, v in changes.items() if v is not None}
        own = {f.name for f in fields(params)}
        for name, value in changes.items():
            if name not in own:
                raise SettingsError(name, value, f"is not a parameter of {type(params).__name__}")
        return replace(params, **changes)


DriveMode = Literal["force", "speed"]


@dataclass(frozen=True)
class ActuatorSettings:
    """The end-effector's drive (the crane's: the trolley's x and y drives and the winch).

    Attributes:
        mode: what a command carries. ``"force"``: the axes' forces, N (gravity not
            pre-compensated), passed through the delay, saturation and lag below.
            ``"speed"``: the axes' speed setpoints, m/s (the end-effector's ẋ_A, ẏ_A, ż_A;
            the crane's ẋ_T, ẏ_T and the rope's L̇), delayed like forces and followed by the
            drive's own speed loop (sim/speed_drive.py): the axes accelerate at
            clip((v_sp − v)/speed_time_constant_s, ±max_accel), with the force that takes,
            saturated at force_min/force_max.
        force_min, force_max: per-axis saturation of the applied force, N.
        lag_s: first-order lag time constant of the force, s (0 = none; force mode only:
            in speed mode the drive's lag is speed_time_constant_s).
        delay_s: transport delay of the command, s (0 = none).
        speed_time_constant_s: the speed loop's time constant τ, s (speed mode).
        max_accel: the speed loop's acceleration limit per axis, m/s² (speed mode). The
            default stays below g, so a crane's winch in speed mode cannot pay out faster
            than its hanging load falls.
    """

    mode: DriveMode = "force"
    force_min: Vec3 = (-60.0, -60.0, -20.0)
    force_max: Vec3 = (60.0, 60.0, 80.0)
    lag_s: float = 0.0
    delay_s: float = 0.0
    speed_time_constant_s: float = 0.02
    max_accel: Vec3 = (5.0, 5.0, 5.0)

    def __post_init__(self) -> None:
        if self.mode not in ("force", "speed"):
            raise SettingsError("mode", self.mode, "must be 'force' or 'speed'")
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
        if not self.speed_time_constant_s > 0:
            raise SettingsError("speed_time_constant_s", self.speed_time_constant_s, "must be > 0")
        if len(self.max_accel) != 3 or not all(a > 0 for a in self.max_accel):
            raise SettingsError("max_accel", self.max_accel, "must be 3 numbers > 0 (m/s²)")
        if self.mode == "speed" and self.lag_s > 0:
            raise SettingsError(
                "lag_s",
                self.lag_s,
                "must be 0 in speed mode: the force lag is force mode's; the speed loop's "
                "lag is speed_time_constant_s",
            )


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
            rest at the origin, pole vertical (a hoisting crane needs one: its rope length).
        fault_angle_deg: a sway beyond this is a fall: the sim stops integrating, degrees.
        command_timeout_s: no fresh command for this long → the safe action, s.
        brake_gain: the hanging load's and the crane's safe action's velocity feedback,
            N·s/m (it holds gravity compensation, or the crane's winch its load, and brakes
            the end-effector, or the trolley and the rope); force mode only: in speed mode
            the safe setpoint is zero and the drives brake by themselves.
        hold: the inverted pole's safe action (an LQR that holds it upright).
        status_hz: how often the sim node publishes its status, Hz.
        seed: seeds every random process; the same seed gives the same run.
        travel_min, travel_max: the end stops of the end-effector's rails, m per axis:
            reaching one is a ``travel_limit`` fault; None = the controller's workspace
            widened by ``travel_margin`` (set by the shell; the bare Simulator then
            has no end stops). A hoisting crane's trolley takes x and y; its rope's stops
            are the winch's range (``length_min``/``length_max``, a ``winch_limit`` fault).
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
