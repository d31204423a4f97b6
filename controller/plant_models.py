"""The plants a controller drives, behind one interface: what the MPC's parts read of a
plant.

* :class:`PoleModel`: the pendulum on the cartesian end-effector (:class:`model.PlantParams`,
  inverted or hanging on a pole of fixed length), planned about its payload's path
  (model/flatness.py);
* :class:`HoistModel`: the hoisting crane (:class:`model.hoist.HoistParams`): a trolley in x
  and y and a winch paying out the rope, planned about the load's path in 3D
  (model/hoist_flatness.py), linearised at one rope length.

Both have the state layout [p (3), ṗ (3), x_AB, y_AB, ẋ_AB, ẏ_AB] (10,) with the input
(3,), the hoist's p being [x_T, y_T, L]. The input is the drives' forces, N, or, with
drives in speed mode (:class:`controller.settings.DriveSettings`), their speed setpoints
v_sp, m/s: the drive's own loop accelerates p at (v_sp − ṗ)/τ whatever the load does, so
the model is the plant's acceleration-input form (model/acceleration_input.py) behind
that lag, and the plan's setpoint over a period is the one that brings ṗ to the plan's
at its end. So the QP (controller/qp.py), the Kalman filter
(controller/estimator.py) and the plan (controller/payload_plan.py) are the same code for
both, built on a model's :class:`LinearModel`, its flat map, its path checks and its
reference's shaping. :func:`plant_model` gives the model of a plant's parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cache, cached_property

import casadi as ca
import numpy as np

from controller.hoist_plan import (
    MIN_TENSION_FRACTION,
    check_rope_at_rest,
    lead_smoothing,
    path_violation,
)
from controller.reference import (
    Reference,
    ReferenceSamples,
    horizontal_accel_cap,
    horizontal_headroom,
    payload_shaping,
    sway_accel_cap,
)
from controller.settings import ControllerSettings, DriveSettings, Limits
from model import NU, NX, VEL, Plant, PlantParams, SettingsError, zoh
from model.acceleration_input import acceleration_input
from model.flatness import flat_output, flat_states, path_point, payload_coordinates
from model.hoist import HoistParams, hoist_functions
from model.hoist_flatness import FlatMapError, hoist_flat_states
from model.kinds import PlantKind, kind_of

#: The hoisting crane's linearisations sit on rope lengths this ratio apart: within one,
#: its sway frequency √(g/L) is at most √1.25 − 1 = 12 % off (measured: one
#: linearisation held 2.5× of length change with the load's mass ±30 %, none held 6×).
SCHEDULE_RATIO = 1.25
#: The share of the drives' acceleration limit the speed-mode path leaves for the drives'
#: lead over the load (see _speed_mode_smoothing); the rest is the feedback's.
SPEED_LEAD_SHARE = 0.5
#: How far past the midpoint between two linearisations (as a fraction of the grid's
#: log step) the rope goes before the model switches.
SCHEDULE_HYSTERESIS = 0.6
#: How far, as a fraction of its length, the rope's estimate may stray beyond the span a
#: planned path gives it (its sway taken at the sway limit) when the linearisations along
#: the path are prepared (HoistModel.linearisations): overshoot, noise (measured: 0.4 %).
SCHEDULE_MARGIN = 0.02


@dataclass(frozen=True)
class LinearModel:
    """A plant linearised at rest: what the QP and the Kalman filter are built on.

    Attributes:
        A (10, 10), B (10, 3): the continuous Jacobians of the dynamics in x and u.
        B_load (10, 3): how a force (N, world frame) on the sphere or load enters.
        u_op (3,): the input at rest, N.
        payload_map (10, 10): the linearised change of coordinates from the state to
            [c (3), ċ (3), sway (2), sway rate (2)], c the planned path's point (the
            position and velocity weights act on it).
        sway_length: the pole's or rope's length, m: the sway's angles as offsets.
    """

    A: np.ndarray
    B: np.ndarray
    B_load: np.ndarray
    u_op: np.ndarray
    payload_map: np.ndarray
    sway_length: float

    def discretize(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The exact zero-order-hold discretisation (Ad (10, 10), Bd (10, 3)) at dt s."""
        return zoh(self.A, self.B, dt)


@cache
def _speed_mode_jacobians(kind: PlantKind) -> ca.Function:
    """(x (10,), p (4,)) -> (∂ẋ/∂x, ∂ẋ/∂a, ∂ẋ/∂f_s) of the acceleration-input form at a = 0,
    f_s = 0: the plant whose actuated coordinates accelerate at a."""
    form = acceleration_input(kind)
    x, a, f_s, p = (ca.SX.sym(n, k) for n, k in (("x", NX), ("a", NU), ("f_s", 3), ("p", 4)))
    xdot = form(x, a, f_s, p)[0]
    at_rest = ca.DM.zeros(NU + 3)
    jac = [ca.substitute(ca.jacobian(xdot, v), ca.vertcat(a, f_s), at_rest) for v in (x, a, f_s)]
    return ca.Function(f"speed_jacobians_{kind}", [x, p], jac)


def _linear(params, x_rest, u_rest, drive: DriveSettings, force_jacobians, payload_map, length):
    """The LinearModel of a plant at rest at x_rest (10,): under its force u_rest (3,) N
    (``force_jacobians``: A, B, B_load there) or, in speed mode, behind the speed loop's
    lag: ẋ = A_a x + B_a a with a = (v_sp − ṗ)/τ, so A = A_a − B_a S/τ (S picks ṗ),
    B = B_a/τ, and the setpoint at rest is 0."""
    if drive.mode == "force":
        A, B, B_load = force_jacobians
        return LinearModel(A, B, B_load, u_rest, payload_map, length)
    jac = _speed_mode_jacobians(kind_of(params))(x_rest, params.as_vector())
    A_a, B_a, B_load = (np.array(m) for m in jac)
    pick_rate = np.zeros((NU, NX))
    pick_rate[:, VEL] = np.eye(NU)
    tau = drive.time_constant_s
    A = A_a - B_a @ pick_rate / tau
    return LinearModel(A, B_a / tau, B_load, np.zeros(NU), payload_map, length)


@dataclass(frozen=True)
class SpeedLoop:
    """The drives' own speed loop as the setpoints must respect it (speed mode).

    The loop accelerates an axis at (v_sp − ṗ)/τ up to its limit a_max (sim/speed_drive.py:
    a real drive's current limit): a setpoint further than a_max·τ from the axis's speed
    accelerates it no more, and the lag the MPC, the filter and the delay's prediction
    model is no longer what the drive does (with two periods of delay a crane driven so
    swung 5° on, a pole fell). Within that reach the lag is exact: over a period of dt
    the speed goes ṗ ← β ṗ + (1 − β) v_sp, β = e^{−dt/τ}, whatever the load does.

    Attributes:
        reach: a_max·τ per axis (3,) m/s.
        beta: e^{−dt/τ}, the lag over one control period.
    """

    reach: np.ndarray
    beta: float

    @classmethod
    def of(cls, drive: DriveSettings, dt: float) -> SpeedLoop | None:
        """The loop of ``drive`` stepped every dt s; None in force mode."""
        if drive.mode == "force":
            return None
        reach = np.asarray(drive.max_accel, dtype=float) * drive.time_constant_s
        return cls(reach, math.exp(-dt / drive.time_constant_s))

    def bound(self, u: np.ndarray, rate: np.ndarray, lower, upper) -> None:
        """Bring the setpoints u (3,) m/s, in place, within reach of the axes' speeds
        ``rate`` (3,) m/s when they act (the drive then accelerates them exactly as the lag
        says, and no slower than it would have beyond), then within [lower, upper] (3,)
        m/s: the limits win."""
        np.minimum(np.maximum(u, rate - self.reach, out=u), rate + self.reach, out=u)
        np.minimum(np.maximum(u, lower, out=u), upper, out=u)

    def bound_ahead(self, ahead: np.ndarray, u, rate, lower, upper) -> None:
        """:meth:`bound` for the setpoints ``ahead`` (m, 3) m/s, in place, that follow
        ``u`` (3,): each within reach of the speeds its period starts at, which the lag
        gives from ``rate`` (3,) m/s when ``u`` acts, then within the limits. Plain Python
        per axis (numpy's bits: the same products and sums, a few µs where numpy's calls
        per row cost tens)."""
        beta, rows = self.beta, ahead.tolist()
        axes = (np.asarray(v, dtype=float).tolist() for v in (self.reach, lower, upper, rate, u))
        for axis, (lead, low, high, now, first) in enumerate(zip(*axes, strict=True)):
            speed = beta * now + (1.0 - beta) * first
            for row in rows:
                bounded = min(max(row[axis], speed - lead), speed + lead)
                row[axis] = min(max(bounded, low), high)
                speed = beta * speed + (1.0 - beta) * row[axis]
        ahead[:] = rows


def _held(X: np.ndarray, U: np.ndarray | None, dt, drive: DriveSettings) -> np.ndarray:
    """The inputs (n − 1, 3) to hold over the n − 1 periods of dt s (a float, or one per
    period (n − 1, 1)) between n samples of a plan's states X (n, 10) and forces U (n, 3)
    N (not read in speed mode): the mean of the forces at each
    period's ends (second-order accurate, where the start's would lag by half a period);
    in speed mode the setpoint that brings ṗ from the period's start to its end through
    the lag, (ṗ_{k+1} − β ṗ_k)/(1 − β) with β = e^{−dt/τ} (exact for the loop)."""
    if drive.mode == "force":
        return 0.5 * (U[:-1] + U[1:])
    beta = np.exp(-np.asarray(dt) / drive.time_constant_s)
    rate = X[:, VEL]
    return (rate[1:] - beta * rate[:-1]) / (1.0 - beta)


@dataclass(frozen=True)
class PoleModel:
    """The pendulum on the end-effector: its model as the controller's parts read it.

    Args:
        params: the plant (what the controller believes).
    """

    #: The pole's length is not measured: the length estimate (controller/adaptation.py)
    #: may correct the model's.
    adapts_length = True

    params: PlantParams
    drive: DriveSettings = field(default_factory=DriveSettings)

    @cached_property
    def linear(self) -> LinearModel:
        """The model linearised upright (or hanging) at rest at the origin."""
        plant = Plant(self.params)
        x_rest, u_rest = plant.equilibrium()
        jacobians = (*plant.linearize(), plant.sphere_force_matrix())
        return _linear(
            self.params, x_rest, u_rest, self.drive, jacobians, payload_coordinates(), self.params.l
        )

    def travel(self, limits: Limits) -> tuple[np.ndarray, np.ndarray]:
        """The range of p = x[0:3] (3,) each, m: the end-effector's workspace."""
        return np.asarray(limits.workspace_min, float), np.asarray(limits.workspace_max, float)

    def input_bounds(self, limits: Limits) -> tuple[np.ndarray, np.ndarray]:
        """The input's hard bounds (3,) each: the limits' force_min, force_max (N, or m/s
        in speed mode)."""
        return np.asarray(limits.force_min, float), np.asarray(limits.force_max, float)

    def flat_states(self, s: ReferenceSamples) -> tuple[np.ndarray, np.ndarray]:
        """States (n, 10) and forces (n, 3) N along n samples of the payload's path."""
        return flat_states(self.params, s.position, s.velocity, s.acceleration, s.jerk, s.snap)

    def held_inputs(self, X: np.ndarray, U: np.ndarray, dt: float) -> np.ndarray:
        """The inputs (n − 1, 3) to hold over the periods of dt s between n plan samples
        (states X (n, 10), forces U (n, 3) N): forces, or the drives' speed setpoints."""
        return _held(X, U, dt, self.drive)

    def path_point(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The payload path's point (3,) m and velocity (3,) m/s of a state x (10,)."""
        return path_point(self.params, x)

    def rescheduled(self, x) -> None:
        """No other linearisation: the pole's length is fixed (the length estimate
        corrects the model's, controller/length_model.py)."""

    def linearisations(self, reference: Reference, settings: ControllerSettings) -> tuple:
        """None to prepare along a path: the pole is never rescheduled (its length
        estimate offers new models: controller/length_model.py)."""
        return ()

    def flat_output(self, x, command, vertical) -> np.ndarray:
        """The path's point and its first four derivatives (5, 3) for a state x (10,)
        under the command (3,) being applied (model.flatness.flat_output, which reads the
        horizontal snap from the force; in speed mode the snap is taken as none)."""
        if self.drive.mode == "speed":
            out = flat_output(self.params, x, np.zeros(3), vertical)
            command = self.params.total_mass * out[2]  # the force of no horizontal snap
        return flat_output(self.params, x, command, vertical)

    def rest_state(self, point) -> np.ndarray:
        """The state (10,) at rest at the path's point ``point`` (3,) m."""
        return np.r_[point, np.zeros(NX - 3)]

    def check_target(self, target: np.ndarray, limits: Limits) -> None:
        """Nothing beyond the workspace, which the reference checks."""

    def path_violation(self, s: ReferenceSamples, times, settings: ControllerSettings):
        """Where the end-effector's path along the samples ``s`` (at ``times`` (n,) s)
        leaves the workspace, in words, or None."""
        lim = settings.limits
        states = self.flat_states(s)[0]
        lo, hi = states[:, :3].min(axis=0), states[:, :3].max(axis=0)
        out = [
            f"{axis} spans [{a:.4g}, {b:.4g}], the workspace [{low}, {high}]"
            for axis, a, b, low, high in zip(
                "xyz", lo, hi, lim.workspace_min, lim.workspace_max, strict=True
            )
            if a < low - 1e-6 or b > high + 1e-6
        ]
        if not out:
            return None
        return (
            f"the end-effector's path to this target would leave the workspace "
            f"({'; '.join(out)}): the pole's lead needs room"
        )

    def shaping(self, settings: ControllerSettings) -> tuple[float, float | None]:
        """The payload path's moving-average width, s, and horizontal jerk cap, m/s³
        ((0, None) without the payload plan)."""
        plan = settings.plan
        if not plan.payload:
            return 0.0, None
        if plan.smoothing_s is not None:
            return plan.smoothing_s, None
        if self.drive.mode == "speed":
            return _speed_mode_smoothing(self.params.l, self.params.g, settings), None
        return payload_shaping(settings.limits, settings.reference, self.params, settings.dt)

    def accel_cap(self, settings: ControllerSettings) -> float:
        """The largest horizontal acceleration a move may ask for, m/s² (in speed mode
        the sway's bound alone: the limits bound setpoints, not forces)."""
        if self.drive.mode == "speed":
            return sway_accel_cap(settings.limits, settings.reference, self.params.g)
        return horizontal_accel_cap(settings.limits, settings.reference, self.params)


@dataclass(frozen=True)
class HoistModel:
    """The hoisting crane: its model as the controller's parts read it, linearised at
    rest on a rope of ``length`` m.

    Its path is the load's, in the world frame with the trolley at height 0 (the load
    hangs at c_z = −L); the workspace box bounds the load's targets, and the winch's range
    [length_min, length_max] the rope. Its force limits are [F_x, F_y, F_w] (the winch's
    force on the rope: −m_s·g holds the load at rest).

    Raises:
        SettingsError: the length is outside the winch's range; in speed mode, a winch
            drive that could pay the rope out fast enough to slacken it
            (:meth:`input_bounds`).
    """

    #: The rope's length is measured (the winch's encoder).
    adapts_length = False

    params: HoistParams
    length: float
    drive: DriveSettings = field(default_factory=DriveSettings)

    def __post_init__(self) -> None:
        p = self.params
        if not p.length_min <= self.length <= p.length_max:
            raise SettingsError(
                "length",
                self.length,
                f"must be within the winch's range [{p.length_min}, {p.length_max}] m",
            )
        payout = (1.0 - MIN_TENSION_FRACTION) * p.g
        if self.drive.mode == "speed" and not self.drive.max_accel[2] <= payout:
            raise SettingsError(
                "drive.max_accel",
                self.drive.max_accel,
                f"z must be at most (1 − MIN_TENSION_FRACTION)·g = {payout:.4g} m/s²: a "
                "winch paying out faster leaves the rope under its tension floor",
            )

    @cached_property
    def linear(self) -> LinearModel:
        """The crane linearised with the load hanging still on a rope of ``length``."""
        p = self.params
        x = np.zeros(NX)
        x[2] = self.length
        u_op = np.array([0.0, 0.0, -p.m_s * p.g])
        jacobians = tuple(
            np.array(m) for m in hoist_functions().jacobians(x, u_op, np.zeros(3), p.as_vector())
        )
        T = payload_coordinates()
        T[2, 2] = T[5, 5] = -1.0  # the load's height is −L to first order
        return _linear(p, x, u_op, self.drive, jacobians, T, self.length)

    def travel(self, limits: Limits) -> tuple[np.ndarray, np.ndarray]:
        """The range of p = [x_T, y_T, L] (3,) each: the trolley's workspace in x and y,
        m, and the winch's range, m."""
        lo, hi = (np.asarray(v, float).copy() for v in (limits.workspace_min, limits.workspace_max))
        lo[2], hi[2] = self.params.length_min, self.params.length_max
        return lo, hi

    def input_bounds(self, limits: Limits) -> tuple[np.ndarray, np.ndarray]:
        """The input's hard bounds (3,) each: the limits' force_min, force_max, and in force
        mode the rope's tension floor (MIN_TENSION_FRACTION of the load's weight, as the
        plan's): linearised at rest the tension depends on the winch's force alone,
        T = m_s (m_w g − F_w)/(m_w + m_s) (the state's entries are zero in its Jacobian), so
        T ≥ floor is F_w ≤ m_w g − floor·(m_w + m_s)/m_s, an upper bound on paying out. In
        speed mode the drive's own acceleration limit is the bound: a load hanging still
        has T = m_s (g − L̈), and the setpoints are kept within the drive's reach
        (:class:`SpeedLoop`), so |L̈| ≤ drive.max_accel's z ≤ (1 − MIN_TENSION_FRACTION) g
        (checked at construction) keeps T at or above the floor (a sway only adds to it)."""
        lo, hi = np.asarray(limits.force_min, float), np.asarray(limits.force_max, float).copy()
        if self.drive.mode == "force":
            p = self.params
            floor = MIN_TENSION_FRACTION * p.m_s * p.g
            hi[2] = min(hi[2], p.m_w * p.g - floor * (p.m_w + p.m_s) / p.m_s)
        return lo, hi

    def flat_states(self, s: ReferenceSamples) -> tuple[np.ndarray, np.ndarray]:
        """States (n, 10) and inputs (n, 3) N along n samples of the load's path.

        Raises:
            FlatMapError: a sample has the load at or above the trolley, or falling.
        """
        x, u, _ = hoist_flat_states(
            self.params, s.position, s.velocity, s.acceleration, s.jerk, s.snap
        )
        return x, u

    def held_inputs(self, X: np.ndarray, U: np.ndarray, dt: float) -> np.ndarray:
        """The inputs (n − 1, 3) to hold over the periods of dt s between n plan samples
        (states X (n, 10), forces U (n, 3) N): forces, or the drives' speed setpoints."""
        return _held(X, U, dt, self.drive)

    def rescheduled(self, x) -> HoistModel | None:
        """The model linearised on the rope of the state x (10,), if it is long enough
        from this one's for the sway's frequency to have moved: a point of the grid
        length_min·SCHEDULE_RATIO^k nearest the rope, once the rope is more than
        SCHEDULE_HYSTERESIS of a grid step from this model's length (so a rope resting
        between two points does not switch back and forth); None otherwise."""
        length = self._in_range(float(x[2]))
        if abs(math.log(length / self.length)) <= SCHEDULE_HYSTERESIS * math.log(SCHEDULE_RATIO):
            return None
        return HoistModel(self.params, self._grid_length(self._grid_index(length)), self.drive)

    def linearisations(
        self, reference: Reference, settings: ControllerSettings
    ) -> tuple[HoistModel, ...]:
        """The models :meth:`rescheduled` may switch to while the load follows the
        reference's move (from its start to its end, sampled every control period): the
        grid points nearest each rope length between the load's shallowest depth and its
        deepest over the cosine of the sway limit (a rope at an angle is longer than the
        load is deep), widened by SCHEDULE_MARGIN; shortest first."""
        dt = settings.dt
        start, end = reference.start_time, reference.end_time()
        times = np.r_[start + dt * np.arange(max(int((end - start) / dt), 0) + 1), end]
        depth = -reference.samples_at(times).position[:, 2]
        lean = math.cos(math.radians(settings.limits.sway_deg))
        shortest = self._in_range(depth.min() * (1.0 - SCHEDULE_MARGIN))
        longest = self._in_range(depth.max() / lean * (1.0 + SCHEDULE_MARGIN))
        lengths = {
            self._grid_length(k)
            for k in range(self._grid_index(shortest), self._grid_index(longest) + 1)
        }
        return tuple(HoistModel(self.params, length, self.drive) for length in sorted(lengths))

    def _in_range(self, length: float) -> float:
        """``length`` m held within the winch's range."""
        return min(max(length, self.params.length_min), self.params.length_max)

    def _grid_index(self, length: float) -> int:
        """The index k of the schedule's grid point length_min·SCHEDULE_RATIO^k nearest
        (in log) a rope of ``length`` m."""
        return round(math.log(length / self.params.length_min) / math.log(SCHEDULE_RATIO))

    def _grid_length(self, k: int) -> float:
        """The schedule's k-th grid length, m (the winch's longest past its end)."""
        return min(self.params.length_min * SCHEDULE_RATIO**k, self.params.length_max)

    def path_point(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The load's position (3,) m and velocity (3,) m/s in a state x (10,)."""
        x_t, y_t, length, vx_t, vy_t, v_l, o_x, o_y, r_x, r_y = np.asarray(x, float).tolist()
        h = math.sqrt(max(length * length - o_x * o_x - o_y * o_y, 1e-12 * length * length))
        h_dot = (length * v_l - o_x * r_x - o_y * r_y) / h
        return np.array([x_t + o_x, y_t + o_y, -h]), np.array([vx_t + r_x, vy_t + r_y, -h_dot])

    def flat_output(self, x, force, vertical) -> np.ndarray:
        """The load's position, velocity and, from its rope's direction, acceleration and
        jerk (5, 3) for a state x (10,); the vertical acceleration, jerk and snap are
        ``vertical`` (the plan's) and the horizontal snap is taken as none. ``force`` is
        not read: the rope's direction gives what the correction needs."""
        c, v = self.path_point(x)
        a_z, j_z, s_z = (float(value) for value in vertical)
        offset, rate = np.asarray(x[6:8], float), np.asarray(x[8:10], float)
        h = -c[2]
        h_dot = -v[2]
        lean = -offset / h  # w_h / w_z: the rope pulls the load towards the trolley
        lean_dot = -(rate / h - offset * h_dot / h**2)
        lift = self.params.g + a_z
        a = np.array([*(lift * lean), a_z])
        j = np.array([*(j_z * lean + lift * lean_dot), j_z])
        return np.array([c, v, a, j, [0.0, 0.0, s_z]])

    def rest_state(self, point) -> np.ndarray:
        """The state (10,) with the load at rest at ``point`` (3,) m: the trolley above it,
        the rope L = −z long."""
        x = np.zeros(NX)
        x[:2] = point[:2]
        x[2] = -point[2]
        return x

    def check_target(self, target: np.ndarray, limits: Limits) -> None:
        """Raise TargetError unless the load at rest at ``target`` hangs on a rope within
        the winch's range (controller.hoist_plan.check_rope_at_rest)."""
        check_rope_at_rest(self.params, target, "target")

    def path_violation(self, s: ReferenceSamples, times, settings: ControllerSettings):
        """The first limit the crane breaks along the load's path samples ``s`` (at
        ``times`` (n,) s): the rope's range, its tension (at least MIN_TENSION_FRACTION of
        the load's weight), the trolley's workspace or the force limits; in words, or None."""
        lim = settings.limits
        try:
            x, u, tension = hoist_flat_states(
                self.params, s.position, s.velocity, s.acceleration, s.jerk, s.snap
            )
        except FlatMapError as exc:
            return f"at t = {times[exc.index]:.4g} s, {exc.reason}"
        if self.drive.mode == "speed":  # the bounds are the setpoints'
            apart = np.r_[True, np.diff(times) > 0.0]  # the end may repeat the last sample
            times, x, tension = times[apart], x[apart], tension[apart]
            held = _held(x, None, np.diff(times)[:, None], self.drive)
            # the last setpoint is held on; a path of one sample (a move to where the load
            # already rests) holds its own speed, the setpoint that keeps it
            u = np.vstack([held, held[-1:] if len(held) else x[-1:, VEL]])
        lo, hi = self.travel(lim)
        names = tuple(f"limits.force bound on {axis}" for axis in "xyz")
        return path_violation(
            self.params, times, x, u, tension, (lo, hi), (lim.force_min, lim.force_max), names
        )

    def shaping(self, settings: ControllerSettings) -> tuple[float, float | None]:
        """The load path's moving-average width, s (plan.smoothing_s, or the trolley's
        lead's: controller.hoist_plan.lead_smoothing), and no jerk cap."""
        plan = settings.plan
        if plan.smoothing_s is not None:
            return plan.smoothing_s, None
        if self.drive.mode == "speed":
            p = self.params
            return _speed_mode_smoothing(p.length_max, p.g, settings), None
        trolley = horizontal_headroom(settings.limits)
        return lead_smoothing(self.params, trolley, settings.reference), None

    def accel_cap(self, settings: ControllerSettings) -> float:
        """The largest horizontal acceleration a move may ask for, m/s²: the load's lean
        stays within 80 % of the sway limit (the rope's tension floor is the path check's)."""
        return sway_accel_cap(settings.limits, settings.reference, self.params.g)


def _speed_mode_smoothing(length: float, g: float, settings: ControllerSettings) -> float:
    """The path's moving-average width τ_s in speed mode, s. The limits bound setpoints, so
    no force budget sets it (controller.reference.payload_shaping,
    controller.hoist_plan.lead_smoothing do in force mode); the average bounds the path's
    snap by 2j/τ_s, so the drives, a pole or rope of ``length`` m away, lead the load by
    an acceleration of up to length·2j/(g τ_s), kept to SPEED_LEAD_SHARE of the drives'
    horizontal acceleration limit. At least two of the longer of the control period and
    the drives' lag. (Measured on a 0.8 → 2 m lowering of the crane: 0.04 s left 0.14° of
    sway, 0.2 s 0.003°.)"""
    drive, move = settings.drive, settings.reference
    jerk = max(move.jerk[0], move.jerk[1])
    accel = min(drive.max_accel[0], drive.max_accel[1])
    lead = 2.0 * length * jerk / (g * SPEED_LEAD_SHARE * accel)
    return max(lead, 2.0 * max(settings.dt, drive.time_constant_s))


#: What the controller's parts take as a plant: its parameters or its model.
AnyPlant = PlantParams | HoistParams | PoleModel | HoistModel


def plant_model(plant: AnyPlant, drive: DriveSettings | None = None) -> PoleModel | HoistModel:
    """The controller's model of a plant with these drives (default: forces): a
    :class:`PoleModel` for PlantParams, a :class:`HoistModel` at the rope's longest length
    for HoistParams (rescheduled from the first state on); a model is itself (with
    ``drive``'s drives if given).

    Raises:
        TypeError: anything else.
    """
    if isinstance(plant, PoleModel | HoistModel):
        return plant if drive is None or drive == plant.drive else replace(plant, drive=drive)
    drive = drive or DriveSettings()
    if isinstance(plant, PlantParams):
        return PoleModel(plant, drive)
    if isinstance(plant, HoistParams):
        return HoistModel(plant, plant.length_max, drive)
    raise TypeError(f"a plant is PlantParams or HoistParams (got {type(plant).__name__})")


__all__ = ["AnyPlant", "HoistModel", "LinearModel", "PoleModel", "plant_model"]
