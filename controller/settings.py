"""The controller's settings: defaults live here, YAML files only override them.

Vectors are per axis ``(x, y, z)``. Every type checks its own values, so a
library user gets the same errors as the config loader: a :class:`model.SettingsError`
naming the field, its value and the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Literal

from model import SettingsError

Vec3 = tuple[float, float, float]


def _check_positive(owner: object, *names: str, allow_zero: bool = False) -> None:
    for name in names:
        value = getattr(owner, name)
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if not (v >= 0 if allow_zero else v > 0):
                bound = ">= 0" if allow_zero else "> 0"
                raise SettingsError(name, value, f"must be {bound}")


def _check_ordered(low_name: str, low: Vec3, high_name: str, high: Vec3) -> None:
    for axis, lo, hi in zip("xyz", low, high, strict=True):
        if not lo < hi:
            raise SettingsError(
                low_name, low, f"must be below {high_name} on every axis ({axis}: {lo} >= {hi})"
            )


#: The largest MPC weight taken: the DARE of the terminal cost found no finite solution
#: at 1e20 on the sway against the force's 1e-2 (and NaN at inf).
MOST_WEIGHT = 1e9
#: The longest command delay the controller keeps the forces for, s: a delay told
#: (``delay.steps``) or considered (``delay.max_s``) beyond it is refused (each period
#: keeps the forces of every candidate: a day's worth of them would not fit).
MOST_DELAY_S = 1.0


@dataclass(frozen=True)
class Weights:
    """Quadratic cost weights of the MPC (per stage; the terminal cost is the DARE's).

    Attributes:
        position: on position error, 1/m², per axis: of the payload (the pole's flat
            output, x_A + x_AB) with plan.payload on, of the end-effector with it off.
        velocity: on the same point's velocity error, (s/m)², per axis.
        sway: on the sphere's horizontal offset x_AB, y_AB from the feed-forward
            sway the reference acceleration calls for, 1/m².
        sway_rate: on the offset's rate error, (s/m)².
        force: on force error from the reference's feed-forward force, 1/N².
        force_rate: on the change of force from one control period to the next, 1/N².
        slack: quadratic penalty on the soft constraints' violation, per unit of
            violation normalised by the limit it breaks, squared (dimensionless).

    Each at most :data:`MOST_WEIGHT` (1e9).
    """

    position: Vec3 = (100.0, 100.0, 100.0)
    velocity: Vec3 = (10.0, 10.0, 10.0)
    sway: float = 100.0
    sway_rate: float = 5.0
    force: float = 1e-2
    force_rate: float = 1e-1
    slack: float = 1e4

    def __post_init__(self) -> None:
        _check_positive(self, "position", "velocity", "force")
        _check_positive(self, "sway", "sway_rate", "force_rate", "slack", allow_zero=True)
        for f in fields(self):
            value = getattr(self, f.name)
            if any(not v <= MOST_WEIGHT for v in (value if isinstance(value, tuple) else (value,))):
                raise SettingsError(
                    f.name, value, f"must be at most {MOST_WEIGHT:g} (finite: the LQR's DARE)"
                )


@dataclass(frozen=True)
class Limits:
    """Constraints of the MPC.

    Attributes:
        force_min, force_max: hard bounds on the total end-effector force, N, per axis
            (u_z's must bracket the weight (m_e+m_s) g for the plant to be holdable).
        sway_deg: soft bound on the pole's angle from the vertical, degrees (0, 90).
        workspace_min, workspace_max: soft box on the end-effector position, m; targets
            outside it are rejected.
        velocity_max: soft bound on |end-effector velocity|, m/s, per axis. With the
            payload plan the end-effector leads its payload by up to (l/g)·jerk, so
            leave that much above the reference's velocity.
        soft_stride: the soft constraints hold on every soft_stride-th stage and on
            the last one (the pendulum's time scale is far longer than a stage).
    """

    force_min: Vec3 = (-40.0, -40.0, 0.0)
    force_max: Vec3 = (40.0, 40.0, 60.0)
    sway_deg: float = 20.0
    workspace_min: Vec3 = (-1.0, -1.0, -0.5)
    workspace_max: Vec3 = (1.0, 1.0, 1.0)
    velocity_max: Vec3 = (2.5, 2.5, 1.0)
    soft_stride: int = 4

    def __post_init__(self) -> None:
        if not self.soft_stride >= 1:
            raise SettingsError("soft_stride", self.soft_stride, "must be >= 1")
        _check_ordered("force_min", self.force_min, "force_max", self.force_max)
        _check_ordered("workspace_min", self.workspace_min, "workspace_max", self.workspace_max)
        if not 0 < self.sway_deg < 90:
            raise SettingsError("sway_deg", self.sway_deg, "must be in (0, 90) degrees")
        _check_positive(self, "velocity_max")


@dataclass(frozen=True)
class ReferenceLimits:
    """Kinematic limits of the Ruckig reference, per axis.

    Attributes:
        velocity: m/s. acceleration: m/s². jerk: m/s³.
    """

    velocity: Vec3 = (0.8, 0.8, 0.5)
    acceleration: Vec3 = (2.0, 2.0, 2.0)
    jerk: Vec3 = (20.0, 20.0, 20.0)

    def __post_init__(self) -> None:
        _check_positive(self, "velocity", "acceleration", "jerk")

    def gentler(self) -> ReferenceLimits:
        """The same velocities at half the acceleration and jerk: the next try of a move
        whose path broke a check."""
        return ReferenceLimits(
            self.velocity,
            tuple(0.5 * a for a in self.acceleration),
            tuple(0.5 * j for j in self.jerk),
        )


@dataclass(frozen=True)
class SolverSettings:
    """OSQP settings, chosen for warm-started MPC (see controller/qp.py for why).

    Attributes:
        max_iter: ADMM iteration cap per step.
        eps_abs, eps_rel: termination tolerances.
        rho: initial ADMM step.
        adaptive_rho_interval: iterations between rho updates; fixed, so iteration
            counts do not depend on the machine's timing (0 turns adaptation off).
        check_termination: iterations between convergence checks (0: never, so
            every solve runs max_iter and ends unsolved — for testing the fallbacks).
        time_limit_fraction: the solve's wall-clock limit as a fraction of
            controller.dt; None = none, so that results depend on iterations only
            (deterministic offline runs and tests).
    """

    max_iter: int = 200
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    rho: float = 0.1
    adaptive_rho_interval: int = 25
    check_termination: int = 1
    time_limit_fraction: float | None = 0.9

    def __post_init__(self) -> None:
        _check_positive(self, "max_iter", "eps_abs", "eps_rel", "rho")
        _check_positive(self, "adaptive_rho_interval", "check_termination", allow_zero=True)
        if self.time_limit_fraction is not None and not 0 < self.time_limit_fraction <= 1:
            raise SettingsError(
                "time_limit_fraction", self.time_limit_fraction, "must be in (0, 1]"
            )


@dataclass(frozen=True)
class TelemetrySettings:
    """How often the controller node publishes its telemetry, Hz (0 = never)."""

    reference_hz: float = 50.0
    plan_hz: float = 10.0
    status_hz: float = 5.0

    def __post_init__(self) -> None:
        _check_positive(self, "reference_hz", "plan_hz", "status_hz", allow_zero=True)


@dataclass(frozen=True)
class EstimatorSettings:
    """The state estimator: a Kalman filter of the sensors' samples (their noise comes
    from ``sensors``, the datasheet) with offset-free disturbances.

    It estimates the state from late, multi-rate samples, and constant force offsets
    on the end-effector's three axes and a constant horizontal force on the sphere, so
    the MPC cancels model errors and holds the equilibrium that a steady push implies.

    Attributes:
        enabled: the disturbances, on by default; off, the filter estimates the state
            only (no offsets, no steady push).
        force_drift: random-walk density of the end-effector force offsets, N/√s.
        sphere_force_drift: random-walk density of the sphere force, N/√s. Keep it
            small for the inverted pole: the lean it implies feeds the MPC's stiff
            sway gain, so noise in it shows up in the force (the crane can take more).
        model_std: process noise on the velocities, m/s per step (model error).
        jump_gate: an innovation beyond this many of its standard deviations is a
            jump of the state (a push), not a disturbance: the filter takes the
            measured state and leaves the disturbance estimate as it was.
    """

    enabled: bool = True
    force_drift: float = 0.5
    sphere_force_drift: float = 0.003
    model_std: float = 1e-4
    jump_gate: float = 20.0

    def __post_init__(self) -> None:
        _check_positive(
            self,
            "jump_gate",
            "force_drift",
            "sphere_force_drift",
            "model_std",
        )


@dataclass(frozen=True)
class PlanSettings:
    """How each move is planned (controller/reference.py, model/flatness.py).

    Attributes:
        payload: plan the payload's (sphere's) path with Ruckig and derive the
            end-effector's motion, force and sway from the pendulum's flat output, so
            the load arrives at rest; the MPC then works about that plan. Off: plan
            the end-effector's path and feed forward the sway l·a/g (the first landing's).
        smoothing_s: the moving average that bounds the payload path's snap, s;
            None: the shortest that keeps the snap's force inside the force limits.
        adapt_length: estimate the pole length from the position and sway samples and
            re-tune with it once trusted (:meth:`AntiSwayController.plant_estimate`).
        adapt_threshold: the relative change of the estimated length that re-tunes
            (dimensionless; 1 %: the inverted pole left 2.3 % long after its first,
            noisier estimate settled 0.4 s late).
        adapt_std: the estimate is trusted once its standard deviation is below this
            share of it (dimensionless).
    """

    payload: bool = True
    smoothing_s: float | None = None
    adapt_length: bool = True
    adapt_threshold: float = 0.01
    adapt_std: float = 0.05

    def __post_init__(self) -> None:
        if self.smoothing_s is not None:
            _check_positive(self, "smoothing_s")
        _check_positive(self, "adapt_threshold", "adapt_std")


@dataclass(frozen=True)
class DelaySettings:
    """The command delay: the periods between sending a force and its acting.

    Attributes:
        steps: the delay known beforehand (the link's, the drive's dead time), control
            periods; the controller predicts the state that far ahead.
        identify: measure it from the response (a sent force's effect on the measured
            velocity, controller/delay.py) and compensate what is measured; needs the
            velocity measured at every period.
        max_s: the largest delay the identification considers, s.

    Both at most :data:`MOST_DELAY_S` (``steps`` in periods of the controller's dt).
    """

    steps: int = 0
    identify: bool = True
    max_s: float = 0.1

    def __post_init__(self) -> None:
        if not self.steps >= 0:
            raise SettingsError("steps", self.steps, "must be >= 0")
        _check_positive(self, "max_s", allow_zero=True)
        if not self.max_s <= MOST_DELAY_S:
            raise SettingsError(
                "max_s", self.max_s, f"must be at most {MOST_DELAY_S:g} s (the delays kept)"
            )


@dataclass(frozen=True)
class DriveSettings:
    """What the rig's drives take, as their datasheet gives it.

    Attributes:
        mode: ``"force"``: forces, N (the MPC's input is the force); ``"speed"``: speed
            setpoints, m/s (the drives run their own speed loop, a first-order lag the
            MPC's model includes). The limits' ``force_min``/``force_max`` bound the
            command either way: N, or m/s in speed mode (then below and above 0 on
            every axis, so each axis can go both ways).
        time_constant_s: the speed loop's time constant τ, s (speed mode).
        max_accel: the speed loop's acceleration limit per axis, m/s² (speed mode): the
            plan's path is smoothed so its lead over the load stays well within it; a
            hoisting crane's winch at most (1 − 0.2)·g, or paying out it could slacken
            the rope.
    """

    mode: Literal["force", "speed"] = "force"
    time_constant_s: float = 0.02
    max_accel: Vec3 = (5.0, 5.0, 5.0)

    def __post_init__(self) -> None:
        if self.mode not in ("force", "speed"):
            raise SettingsError("mode", self.mode, 'must be "force" or "speed"')
        _check_positive(self, "time_constant_s", "max_accel")


#: The most forces a command carries ahead of its own (``Command.ahead``).
MAX_AHEAD = 64


@dataclass(frozen=True)
class ControllerSettings:
    """Everything the controller needs besides the plant.

    Attributes:
        dt: control period and MPC stage length, s.
        horizon: MPC stages (>= 1).
        correction_blocks: the QP's correction to the closed-form optimum is held
            constant over this many blocks of stages, growing geometrically from one
            stage (move blocking; the feed-forward itself is exact at every stage).
        state_timeout_s: the node's watchdog: no state for this long is a fault, s.
        ahead_s: each command also carries the forces the step plans for this long
            after its own (``Command.ahead``; at most the horizon's N − 1 periods and 64
            of them, MAX_AHEAD), s: a rig plays them over the periods no fresh
            command reaches in time; 0 = none (the rig holds the last force).
    """

    dt: float = 0.005
    horizon: int = 40
    correction_blocks: int = 10
    weights: Weights = field(default_factory=Weights)
    limits: Limits = field(default_factory=Limits)
    reference: ReferenceLimits = field(default_factory=ReferenceLimits)
    plan: PlanSettings = field(default_factory=PlanSettings)
    solver: SolverSettings = field(default_factory=SolverSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    delay: DelaySettings = field(default_factory=DelaySettings)
    telemetry: TelemetrySettings = field(default_factory=TelemetrySettings)
    drive: DriveSettings = field(default_factory=DriveSettings)
    state_timeout_s: float = 0.25
    ahead_s: float = 0.05

    def __post_init__(self) -> None:
        _check_positive(self, "dt", "state_timeout_s")
        _check_positive(self, "ahead_s", allow_zero=True)
        if round(self.ahead_s / self.dt) > MAX_AHEAD:
            raise SettingsError(
                "ahead_s", self.ahead_s, f"must be at most {MAX_AHEAD} periods of dt = {self.dt} s"
            )
        if not self.horizon >= 1:
            raise SettingsError("horizon", self.horizon, "must be >= 1")
        if not self.delay.steps * self.dt <= MOST_DELAY_S:
            raise SettingsError(
                "delay.steps",
                self.delay.steps,
                f"must be at most {MOST_DELAY_S:g} s of periods (dt = {self.dt} s)",
            )
        if not 1 <= self.correction_blocks <= self.horizon:
            raise SettingsError(
                "correction_blocks",
                self.correction_blocks,
                f"must be in [1, horizon = {self.horizon}]",
            )
        if self.drive.mode == "speed":  # the limits bound speed setpoints, m/s
            for name in ("force_min", "force_max"):
                bound = getattr(self.limits, name)
                if not all((b < 0.0) if name == "force_min" else (b > 0.0) for b in bound):
                    raise SettingsError(
                        f"limits.{name}",
                        bound,
                        f"must be {'< 0' if name == 'force_min' else '> 0'} m/s on every axis "
                        "with speed-mode drives (drive.mode = 'speed': the limits bound the "
                        "speed setpoints, and an axis whose setpoints cannot change sign "
                        "cannot come back)",
                    )

    @property
    def ahead_steps(self) -> int:
        """The periods of forces a command carries ahead of its own (see ``ahead_s``)."""
        return min(round(self.ahead_s / self.dt), self.horizon - 1)
