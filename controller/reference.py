"""Jerk-limited paths from Ruckig, optionally smoothed, sampled over the MPC horizon.

The controller plans one of two paths with Ruckig (``controller.plan.payload``):

* the **payload's** (the sphere's, in end-effector-at-rest coordinates: the sphere's
  position minus its rest offset ``(0, 0, ±l)``), smoothed by a moving average of
  ``smoothing_s`` seconds. Ruckig's profile has piecewise-constant jerk; the
  average makes its snap (4th derivative) bounded, ``|snap| ≤ 2·j_max/τ``. The
  end-effector's motion then follows from the pendulum's flat output
  (``model.flatness``): it needs the payload's snap for its acceleration, so the
  force stays finite. The payload arrives at rest ``τ`` after Ruckig's own end.
* the **end-effector's**, unsmoothed (τ = 0): the first landing's reference.

A path is a table of constant-jerk segments per axis on the global time axis
(:class:`_Path`). A new target splices Ruckig's new profile in at the time of the
request, from the path's own position, velocity and acceleration there, so
position to acceleration stay continuous; the average then reads the old path over
the last τ and the new one after, so its derivatives up to jerk stay continuous too.

Only Ruckig's state-to-state calculation is used: the community build sends
``intermediate_positions`` to a remote service, and a control loop must never
make a network call. Ruckig's position limits are a Pro feature, so the
workspace is enforced here: a target outside it, or a profile whose position
extrema leave it, is rejected (the average never leaves the profile's hull).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Trajectory

from controller.settings import Limits, ReferenceLimits
from model import PlantParams

#: The second moving average's width as a fraction of the first's: it makes the snap
#: continuous (so the force is), at the price of that much more time per move.
SECOND_AVERAGE = 0.1


#: How long before a new move branches off (and its averages start reading) the path
#: keeps its old segments, s: a move planned ahead branches up to this far after the
#: steps still reading the old path (controller/planning.py, PreparedMove).
KEPT_BEFORE_S = 0.1

#: The most samples a move's grid is cached for (a finer grid is evaluated per call).
MAX_GRID = 20_000
#: The fewest samples of a move's grid evaluated at once (see Reference.sample).
GRID_CHUNK = 64


class TargetError(ValueError):
    """A target the controller refuses (outside the workspace, malformed, unreachable)."""


@dataclass(frozen=True)
class ReferenceSamples:
    """The path on the horizon grid t0 + k·dt, k = 0..N.

    Attributes:
        position, velocity, acceleration, jerk, snap: (N+1, 3) in m, m/s, m/s², m/s³,
            m/s⁴ (snap is zero for an unsmoothed path: its jerk is piecewise constant).
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray

    def columns(self) -> tuple[np.ndarray, ...]:
        """(position, velocity, acceleration, jerk, snap)."""
        return (self.position, self.velocity, self.acceleration, self.jerk, self.snap)


class _Grid:
    """A move's path on its control grid t_start + j·dt, j < count, filled from the
    start as far as ``filled``: five (count, 3) columns, as in ReferenceSamples."""

    def __init__(self, dt: float, count: int):
        self.dt, self.count, self.filled = dt, count, 0
        self.columns = tuple(np.empty((count, 3)) for _ in range(5))


def horizontal_accel_cap(limits: Limits, reference: ReferenceLimits, plant: PlantParams) -> float:
    """The largest horizontal acceleration a move may ask for, m/s².

    The smaller of two: the acceleration whose lean, atan(a/(g − a_z)) with the
    vertical acceleration limit a_z working against gravity (a lowering that
    brakes), is 80 % of the sway limit, so the planned sway leaves room for
    feedback; and 80 % of the horizontal force headroom over the total mass, so the
    reference never asks for more than the MPC may give.
    """
    by_force = 0.8 * max(horizontal_headroom(limits), 0.0) / plant.total_mass
    return float(min(sway_accel_cap(limits, reference, plant.g), by_force))


def sway_accel_cap(limits: Limits, reference: ReferenceLimits, g: float) -> float:
    """The horizontal acceleration, m/s², whose lean atan(a/(g − a_z)), with the vertical
    acceleration limit a_z working against gravity g m/s² (a lowering that brakes), is 80 %
    of the sway limit: the cap a move's planned sway leaves room for feedback under."""
    lift = max(g - reference.acceleration[2], 0.1 * g)
    return float(lift * np.tan(np.radians(0.8 * limits.sway_deg)))


def payload_shaping(
    limits: Limits, reference: ReferenceLimits, plant: PlantParams, dt: float
) -> tuple[float, float]:
    """(τ s, horizontal jerk cap m/s³): the moving average and jerk a payload path
    needs so that the force limits can follow it.

    Averaging a profile of jerk up to j over τ bounds its snap by 2j/τ; the
    end-effector then accelerates by up to (l/g)·2j/τ more than the payload
    (model/flatness.py, small sway), which costs m_e·(l/g)·2j/τ of force on top of
    the total mass's (m_e+m_s)·a. So τ = k·j with k = 2·m_e·l/(g·F), F the force left
    for it from 70 % of the horizontal headroom (the rest is for feedback, and for a
    pole up to 30 % longer than the model, whose lead costs that much more). A move
    then takes about a/j (the jerk phases) + 1.25·k·j (the averages) longer than
    an instant-acceleration one: least at j* = √(a/(1.25·k)), so the jerk is
    capped there. τ is at least two control periods.
    """
    headroom = max(horizontal_headroom(limits), 1e-9)
    accel = min(
        max(reference.acceleration[0], reference.acceleration[1]),
        horizontal_accel_cap(limits, reference, plant),
    )
    budget = max(0.7 * headroom - plant.total_mass * accel, 0.2 * headroom)
    k = 2.0 * plant.m_e * plant.l / (plant.g * budget)
    jerk_cap = float(np.sqrt(accel / ((1.0 + SECOND_AVERAGE) * k)))
    jerk = min(max(reference.jerk[0], reference.jerk[1]), jerk_cap)
    return float(max(k * jerk, 2.0 * dt)), jerk_cap


def horizontal_headroom(limits: Limits) -> float:
    """The smallest horizontal force bound, N."""
    return min(-limits.force_min[0], limits.force_max[0], -limits.force_min[1], limits.force_max[1])


class Reference:
    """A 3-DoF jerk-limited path that replans from its own current state.

    Args:
        limits: default per-axis velocity, acceleration and jerk limits.
        workspace: the box targets and profiles must stay in.
        position: where the path starts, at rest, (3,) m.
        t: the time it starts, s.
        max_horizontal_accel: the largest horizontal acceleration a move may ask for,
            m/s² (None: no cap; see :func:`horizontal_accel_cap`). Each move shares
            it between x and y by what the move needs (see ``_plan``).
        smoothing_s: the moving average's width τ, s (0: none).
        max_horizontal_jerk: the largest x and y jerk a move may ask for, m/s³
            (None: no cap; see :func:`payload_shaping`).
    """

    def __init__(
        self,
        limits: ReferenceLimits,
        workspace: Limits,
        position,
        t: float = 0.0,
        max_horizontal_accel: float | None = None,
        smoothing_s: float = 0.0,
        max_horizontal_jerk: float | None = None,
    ):
        self._otg = Ruckig(3)
        self._max_horizontal_accel = max_horizontal_accel
        self._max_horizontal_jerk = max_horizontal_jerk
        self._limits = limits
        self._workspace = workspace
        self._smoothing = _smoothing(smoothing_s)
        #: Increments whenever the path changes (for callers' caches).
        self.version = 0
        self._base: tuple | None = None  # a clone's: what it was cloned from (adopt)
        self._restart(t, np.asarray(position, dtype=float).reshape(3), np.zeros(3))

    @property
    def target(self) -> np.ndarray:
        """Where the path ends, (3,) m."""
        return self._target.copy()

    @property
    def start_time(self) -> float:
        """When the current move started (the last target or reset), s."""
        return self._t_start

    @property
    def smoothing_s(self) -> float:
        """The moving average's width τ, s."""
        return self._smoothing

    def end_time(self) -> float:
        """The time the path reaches its target at rest, s (smoothing and a correction
        included)."""
        end = self._t_start + self.duration()
        if self._correction is not None:
            end = max(end, self._correction.end)
        return end

    def duration(self) -> float:
        """The current move's duration from its start, s (0 when at rest): until the
        unsmoothed path's arrival plus the smoothing's window. A target the path already
        rests at starts no profile, but the smoothed path may still be arriving."""
        return max(self._arrival + self._window() - self._t_start, 0.0)

    def retune(
        self,
        limits: ReferenceLimits,
        workspace: Limits,
        max_horizontal_accel: float | None = None,
        smoothing_s: float | None = None,
        max_horizontal_jerk: float | None = None,
    ) -> None:
        """New default limits and caps for the next target (the running move keeps its
        own); a new smoothing width applies at once (the path is re-read through it)."""
        self._limits = limits
        self._workspace = workspace
        self._max_horizontal_accel = max_horizontal_accel
        self._max_horizontal_jerk = max_horizontal_jerk
        if smoothing_s is not None and smoothing_s != self._smoothing:
            self._smoothing = _smoothing(smoothing_s)
            self._invalidate()

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration), each (3,), at time t."""
        s = self._evaluate(np.array([float(t)]))
        return s.position[0], s.velocity[0], s.acceleration[0]

    def reset(self, t: float, position, velocity=(0.0, 0.0, 0.0)) -> None:
        """Restart from a measured state, so that resuming control has no jump.

        The path starts at the measured position and velocity (as if it had moved at
        that velocity before) and brakes to rest under its jerk limits; it then holds
        where it stopped.
        """
        position = np.asarray(position, dtype=float).reshape(3)
        velocity = np.asarray(velocity, dtype=float).reshape(3)
        self._restart(t, position, velocity)
        if np.any(velocity != 0.0):
            inp = self._input(position, velocity, np.zeros(3), self._limits)
            inp.control_interface = ControlInterface.Velocity
            inp.target_velocity = [0.0, 0.0, 0.0]
            trajectory = self._run(inp, "a stop from the measured state")
            self._path.splice(t, trajectory)
            self._arrival = t + trajectory.duration
            self._target = np.array(trajectory.at_time(trajectory.duration)[0])
        self._invalidate()

    def set_target(self, t: float, position, limits: ReferenceLimits | None = None) -> float:
        """Replan from the path's state at ``t`` to ``position`` at rest.

        Args:
            t: now, s (not before the current move's start).
            position: target (3,) m, inside the workspace.
            limits: optional per-move limits (default: the configured ones).

        Returns:
            The new move's duration, s (smoothing included).

        Raises:
            TargetError: the target is not 3 finite numbers, lies outside the
                workspace, its profile would leave it, or Ruckig cannot plan it.
                The reference is then exactly as it was.
        """
        target = self.check_target(position)
        t = max(float(t), self._t_start)
        p, v, a = self._path.state(t)
        trajectory = self._plan(p, v, a, target, limits or self._limits)
        self._check_extrema(trajectory)
        self._path.splice(t, trajectory, target)
        self._path.prune(t - self._window() - KEPT_BEFORE_S)
        self._t_start = t
        # a move of no length arrives now, unless the path rested there already (a
        # target at the point where a move had just started is no move at all)
        self._arrival = (
            t + trajectory.duration if trajectory.duration > 0.0 else min(self._arrival, t)
        )
        self._target = target
        self._invalidate()
        return self.duration()

    def snapshot(self) -> tuple:
        """Everything a move changes, for :meth:`restore` (a trial move that is refused)."""
        return (
            self._path.copy(),
            self._correction,
            self._t_start,
            self._arrival,
            self._target.copy(),
            self.version,
        )

    def clone(self) -> Reference:
        """An independent copy to plan a move on elsewhere (another thread: it has its own
        Ruckig), then hand back with :meth:`adopt`. Cheap: the path's few segments."""
        other = copy.copy(self)
        other._otg = Ruckig(3)
        other._path = self._path.copy()
        other._target = self._target.copy()
        other._grid = None
        other._base = self._planning_inputs()
        return other

    def unchanged_since(self, trial: Reference) -> bool:
        """Whether this reference is as it was when ``trial`` was cloned from it (no
        move, restart, correction or re-tune since)."""
        return trial._base == self._planning_inputs()

    def adopt(self, trial: Reference) -> bool:
        """Take the path planned on ``trial`` (a :meth:`clone` of this reference) if this
        one is :meth:`unchanged_since` the clone, with what the trial sampled of it on
        the control grid; returns whether it did (it then has a new version)."""
        if not self.unchanged_since(trial):
            return False
        self.restore(trial.snapshot())
        self._invalidate()
        self._grid, trial._grid = trial._grid, None  # the same path's samples
        return True

    def _planning_inputs(self) -> tuple:
        """What a move planned from this reference depends on besides the target."""
        return (
            self.version,
            self._limits,
            self._workspace,
            self._max_horizontal_accel,
            self._max_horizontal_jerk,
            self._smoothing,
        )

    def restore(self, snapshot: tuple) -> None:
        """Back to a :meth:`snapshot`, exactly (its version too)."""
        path, self._correction, self._t_start, self._arrival, target, version = snapshot
        self._path = path.copy()
        self._target = target.copy()
        self._invalidate()
        self.version = version

    def correct(self, t: float, deviation: np.ndarray, min_duration: float) -> None:
        """Add a smooth correction from ``deviation`` at t to nothing, so that the path
        starts again from where the payload really is (after the model changed).

        Args:
            t: when the correction starts, s.
            deviation: (5, 3) the payload's position, velocity, acceleration, jerk
                and snap minus the path's at t.
            min_duration: the correction lasts until the move's end, at least this, s.
        """
        if self._correction is not None:  # what is left of the last one joins this one
            deviation = deviation + self._correction.derivatives(np.array([t]))[:, 0]
        duration = max(self._t_start + self.duration() - t, min_duration)
        self._correction = _Correction(t, duration, np.asarray(deviation, dtype=float))
        self._invalidate()

    def check_target(self, position) -> np.ndarray:
        """``position`` as a (3,) array if it is 3 finite numbers inside the workspace.

        Raises:
            TargetError: otherwise, saying which axis is out and by how much.
        """
        try:
            target = np.asarray(position, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise TargetError(
                f"target position must be 3 finite numbers (got {position!r})"
            ) from exc
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise TargetError(f"target position must be 3 finite numbers (got {position!r})")
        self._check_inside(target, "target")
        return target

    def sample(self, t0: float, dt: float, n: int) -> ReferenceSamples:
        """The path at t0 + k·dt for k = 0..n, exact.

        On a move's grid t_start + j·dt the path is evaluated in chunks of at least
        GRID_CHUNK samples as the calls reach them, and later calls on the grid (the
        control loop's, one dt apart) are slices of it: no call evaluates the whole
        move at once. Off the grid it evaluates the n + 1 samples directly.
        """
        if t0 >= self.end_time():
            pos = np.tile(self._target, (n + 1, 1))
            zeros = np.zeros((n + 1, 3))
            return ReferenceSamples(pos, zeros, zeros, zeros, zeros)
        j = (t0 - self._t_start) / dt
        k = round(j)
        end = k + n + 1
        count = max(int(np.ceil(self.duration() / dt)) + n + 2, end)
        if abs(j - k) > 1e-6 or k < 0 or count > MAX_GRID:
            return self.samples_at(t0 + dt * np.arange(n + 1))
        grid = self._grid
        if grid is None or grid.dt != dt or end > grid.count:
            grid = self._grid = _Grid(dt, max(count, end))
        if end > grid.filled:
            stop = min(grid.count, max(end, grid.filled + GRID_CHUNK))
            times = self._t_start + dt * np.arange(grid.filled, stop)
            for column, values in zip(grid.columns, self._evaluate(times).columns(), strict=True):
                column[grid.filled : stop] = values
            grid.filled = stop
        return ReferenceSamples(*(column[k:end] for column in grid.columns))

    def samples_at(self, times: np.ndarray) -> ReferenceSamples:
        """The path at the absolute ``times`` (n,) s, evaluated (no caching)."""
        return self._evaluate(np.asarray(times, dtype=float))

    # -- internals ----------------------------------------------------------------
    def _window(self) -> float:
        """How far back the two moving averages read the path, s (τ₁ + τ₂)."""
        return self._smoothing * (1.0 + SECOND_AVERAGE)

    def _restart(self, t: float, position: np.ndarray, velocity: np.ndarray) -> None:
        self._path = _Path(t, position, velocity)
        self._correction: _Correction | None = None
        self._t_start = float(t)
        self._arrival = -math.inf  # when the unsmoothed path comes to rest, s
        self._target = position.copy()

    def _invalidate(self) -> None:
        self.version += 1
        self._grid: _Grid | None = None

    def _evaluate(self, times: np.ndarray) -> ReferenceSamples:
        """The (smoothed) path at absolute ``times`` (n,), past the end at rest."""
        end = self.end_time()
        times = np.minimum(times, end)
        tau1 = self._smoothing
        if tau1 == 0.0:
            _, _, p, v, a, j = self._path.evaluate(times)
            d = [p, v, a, j, np.zeros_like(p)]
        else:
            d = self._averaged(times, tau1)
        if self._correction is not None:
            for k, extra in enumerate(self._correction.derivatives(times)):
                d[k] = d[k] + extra
        # At and past the end: exactly the target at rest, not the last segment's
        # rounding (a velocity of 1e-16 m/s there makes Ruckig plan a detour from it).
        ended = times >= end
        if np.any(ended):
            d[0] = np.where(ended[:, None], self._target, d[0])
            for k in range(1, 5):
                d[k] = np.where(ended[:, None], 0.0, d[k])
        return ReferenceSamples(*d)

    def _averaged(self, times: np.ndarray, tau1: float) -> list[np.ndarray]:
        """The path through its two moving averages: (p, v, a, j, snap) at ``times``."""
        # Two moving averages, of τ₁ and τ₂: the n-th derivative of the result is a
        # second difference of the path's (n−2)-th (its double integral for n = 0).
        tau2 = SECOND_AVERAGE * tau1
        n = times.shape[0]
        lags = np.array([0.0, tau1, tau2, tau1 + tau2])
        e = self._path.evaluate((times[None, :] - lags[:, None]).ravel())  # 4 lags, once
        scale = 1.0 / (tau1 * tau2)
        return [(x[:n] - x[n : 2 * n] - x[2 * n : 3 * n] + x[3 * n :]) * scale for x in e[:5]]

    def _plan(
        self, p: np.ndarray, v: np.ndarray, a: np.ndarray, target: np.ndarray, limits
    ) -> Trajectory:
        """Ruckig from (p, v, a), each (3,), to ``target`` (3,) m at rest under ``limits``,
        the x/y jerks capped at max_horizontal_jerk and |a_xy| at max_horizontal_accel.

        The acceleration cap is shared between x and y by per-axis limits whose squares
        sum to its square, so |a_xy| stays below it whatever Ruckig's synchronisation
        does. The shares follow what the move needs, not the line to the target: a
        mid-move state moving across that line must brake the other axis, and a share
        by the line's direction left it 10 % of the cap (a 3 s retarget took 9 s and
        overshot by 0.9 m). So the move is first planned with each axis capped alone;
        if its peak accelerations already keep |a_xy| below the cap it stands, else the
        cap is shared in proportion to those peaks or to the line's direction, each
        share at least 10 % of the cap, whichever arrives first.
        """
        jerk = list(limits.jerk)
        if self._max_horizontal_jerk is not None:
            jerk[0], jerk[1] = (min(jerk[i], self._max_horizontal_jerk) for i in range(2))

        def capped(caps) -> Trajectory:  # x and y accelerations capped at caps (2,)
            acc = _horizontal(limits.acceleration, caps)
            return self._run_to(p, v, a, target, ReferenceLimits(limits.velocity, acc, tuple(jerk)))

        cap = self._max_horizontal_accel
        if cap is None:
            return capped((math.inf, math.inf))
        alone = capped((cap, cap))
        peaks = _peak_accelerations(alone)[:2]
        if np.hypot(*peaks) <= cap:
            return alone
        shared = (capped(_shares(cap, d, a[:2])) for d in (peaks, (target - p)[:2]))
        return min(shared, key=lambda trajectory: trajectory.duration)

    def _run_to(self, p, v, a, target: np.ndarray, limits: ReferenceLimits) -> Trajectory:
        """Ruckig from (p, v, a) to ``target`` at rest under ``limits`` as they are."""
        inp = self._input(p, v, a, limits)
        inp.target_position = list(target)
        return self._run(inp, f"to {list(target)}")

    @staticmethod
    def _input(p, v, a, limits: ReferenceLimits) -> InputParameter:
        inp = InputParameter(3)
        inp.current_position = list(p)
        inp.current_velocity = list(v)
        inp.current_acceleration = list(a)
        inp.max_velocity = list(limits.velocity)
        inp.max_acceleration = list(limits.acceleration)
        inp.max_jerk = list(limits.jerk)
        return inp

    def _run(self, inp: InputParameter, what: str) -> Trajectory:
        trajectory = Trajectory(3)
        try:
            result = self._otg.calculate(inp, trajectory)
        except (RuntimeError, RuckigError) as exc:  # Ruckig throws on inputs it cannot take
            raise TargetError(f"Ruckig could not plan {what}: {exc}") from exc
        if result not in (Result.Working, Result.Finished) or not np.isfinite(trajectory.duration):
            raise TargetError(f"Ruckig could not plan {what}: {result}")
        return trajectory

    def _check_inside(self, point: np.ndarray, what: str) -> None:
        lo = np.asarray(self._workspace.workspace_min)
        hi = np.asarray(self._workspace.workspace_max)
        outside = [
            f"{axis} = {value:.4g} not in [{low}, {high}]"
            for axis, value, low, high in zip("xyz", point, lo, hi, strict=True)
            if not low <= value <= high
        ]
        if outside:
            raise TargetError(f"{what} outside the workspace: {', '.join(outside)}")

    def _check_extrema(self, trajectory: Trajectory) -> None:
        lo = np.asarray(self._workspace.workspace_min)
        hi = np.asarray(self._workspace.workspace_max)
        spans = [_position_span(profile) for profile in trajectory.profiles[0]]
        for axis, (a, b), low, high in zip("xyz", spans, lo, hi, strict=True):
            if a < low - 1e-9 or b > high + 1e-9:
                raise TargetError(
                    f"the trajectory to this target would leave the workspace on {axis}: "
                    f"it spans [{a:.4g}, {b:.4g}], the workspace [{low}, {high}]"
                )


def _position_span(profile) -> tuple[float, float]:
    """The least and greatest position (m) of one axis's Ruckig profile, exact: at its
    phases' ends and where its velocity v + a·τ + j·τ²/2 crosses zero inside a phase.
    (Ruckig's own ``position_extrema`` can miss a crossing inside a phase of constant
    acceleration after a retarget at speed: pantor/ruckig#215.)"""
    h, p, v, a, j = [], [], [], [], []
    for phases in (profile.brake, profile.accel, profile):
        for k, duration in enumerate(phases.t):
            if duration > 0.0:  # (a pre-phase's unused slot holds zeros)
                h.append(duration)
                p.append(phases.p[k])
                v.append(phases.v[k])
                a.append(phases.a[k])
                j.append(phases.j[k])
    h, p, v, a, j = (np.array(x) for x in (h, p, v, a, j))
    ends = [*p, profile.p[-1]]
    disc = np.sqrt(np.maximum(a * a - 2.0 * j * v, 0.0))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # dropped below
        roots = np.stack([(-a + disc) / j, (-a - disc) / j, -v / a])
    roots[:2, np.abs(j) < 1e-12] = np.nan  # constant acceleration: the linear root
    roots[2, np.abs(j) >= 1e-12] = np.nan
    inside = np.isfinite(roots) & (roots > 0.0) & (roots < h)
    tau = np.where(inside, roots, 0.0)
    at = p + v * tau + a * tau**2 / 2.0 + j * tau**3 / 6.0
    values = np.concatenate([ends, at[inside]])
    return float(values.min()), float(values.max())


def _horizontal(acceleration, caps) -> tuple[float, float, float]:
    """The per-axis ``acceleration`` (3,) m/s² with x and y capped at ``caps`` (2,)."""
    return (min(acceleration[0], caps[0]), min(acceleration[1], caps[1]), acceleration[2])


def _shares(cap: float, direction, current) -> np.ndarray:
    """Per-axis x/y acceleration limits (2,) m/s² whose squares sum to ``cap`` m/s²
    squared, so any x/y acceleration within them is within the cap.

    They follow ``direction`` (2,) (a zero one shares equally), each at least 10 % of
    the cap; and at least the path's ``current`` x/y acceleration (2,) m/s² when that is
    within the cap, the other axis then taking what is left (at least 10 %): an axis
    started above its limit brakes to it first, and the two together could exceed
    the cap meanwhile.
    """
    d = np.abs(np.asarray(direction, dtype=float))
    norm = np.hypot(*d)
    d = np.maximum(d / norm, 0.1) if norm > 1e-9 else np.ones(2)
    caps = cap * d / np.hypot(*d)
    now = np.abs(np.asarray(current, dtype=float))
    short = now > caps
    if np.any(short) and np.hypot(*now) <= cap * (1 + 1e-9):  # then one axis: |caps| = cap
        i = int(np.argmax(short))
        caps[i] = now[i]
        caps[1 - i] = max(np.sqrt(max(cap**2 - now[i] ** 2, 0.0)), 0.1 * cap)
    return caps


def _peak_accelerations(trajectory: Trajectory) -> np.ndarray:
    """Each axis's largest |acceleration| over ``trajectory``, (3,) m/s²: at a phase's
    boundary, its jerk being constant (the brake and acceleration pre-phases included)."""
    peaks = []
    for profile in trajectory.profiles[0]:
        values = list(profile.a)
        for pre in (profile.brake, profile.accel):
            if pre.duration > 0:
                values += list(pre.a)
        peaks.append(max(abs(x) for x in values))
    return np.array(peaks)


def _smoothing(value: float) -> float:
    if not value >= 0.0:
        raise ValueError(f"smoothing_s must be >= 0 (got {value!r})")
    return float(value)


class _Correction:
    """A polynomial of degree 9 per axis from a deviation (value and first four
    derivatives) at t0 to zero (value and first four derivatives) at t0 + T."""

    ORDER = 10  # coefficients

    def __init__(self, t0: float, duration: float, deviation: np.ndarray):
        self.t0, self.end = t0, t0 + duration
        n = self.ORDER
        lhs = np.zeros((n, n))
        for k in range(5):
            lhs[k, k] = _falling(k, k)  # the k-th derivative at 0: a_k·k!
            for i in range(k, n):  # and at T
                lhs[5 + k, i] = _falling(i, k) * duration ** (i - k)
        rhs = np.zeros((n, 3))
        rhs[:5] = deviation
        self._coeffs = np.linalg.solve(lhs, rhs)  # (10, 3)

    def derivatives(self, times: np.ndarray) -> np.ndarray:
        """(5, n, 3): the correction and its first four derivatives at ``times`` (n,)."""
        tau = times - self.t0
        inside = ((tau >= 0.0) & (times <= self.end))[:, None]
        out = np.zeros((5, times.shape[0], 3))
        for k in range(5):
            powers = np.stack(
                [
                    _falling(i, k) * tau ** (i - k) if i >= k else 0.0 * tau
                    for i in range(self.ORDER)
                ],
                axis=1,
            )
            out[k] = np.where(inside, powers @ self._coeffs, 0.0)
        return out


def _falling(i: int, k: int) -> float:
    """i·(i−1)·…·(i−k+1): the factor the k-th derivative puts on t^i."""
    return float(np.prod(np.arange(i - k + 1, i + 1)))


class _Path:
    """A path as constant-jerk segments per axis on the global time axis.

    Each axis holds segment start times (S,) and coefficients (S, 6): the path's
    double and single integral II and I, position p, velocity v, acceleration a at
    the start, and the jerk j. The integrals' constants are arbitrary (the moving
    averages difference them away). The first segment also extends backwards in
    time (a path that was at rest, or moving at its start velocity), and the last
    one forwards (at rest at the target).
    """

    def __init__(self, t: float, position: np.ndarray, velocity: np.ndarray):
        self._starts = [np.array([float(t)]) for _ in range(3)]
        self._coeffs = [
            np.array([[0.0, 0.0, position[i], velocity[i], 0.0, 0.0]]) for i in range(3)
        ]

    def copy(self) -> _Path:
        """An independent copy (splice and prune change the segments in place)."""
        other = _Path.__new__(_Path)
        other._starts = [a.copy() for a in self._starts]
        other._coeffs = [c.copy() for c in self._coeffs]
        return other

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a) at t, each (3,)."""
        _, _, p, v, a, _ = self.evaluate(np.array([t]))
        return p[0], v[0], a[0]

    def splice(self, t: float, trajectory: Trajectory, end: np.ndarray | None = None) -> None:
        """Follow ``trajectory`` (started at the path's state at t) from t on, then rest
        at ``end`` (3,) m (default: where the trajectory ends; a target removes rounding)."""
        at_t = self.evaluate(np.array([t]))
        for axis, profile in enumerate(trajectory.profiles[0]):
            durations, jerks, acc, vel, pos = [], [], [], [], []
            for pre in (profile.brake, profile.accel):
                if pre.duration > 0:
                    durations += list(pre.t)
                    jerks += list(pre.j)
                    acc += list(pre.a)
                    vel += list(pre.v)
                    pos += list(pre.p)
            durations += list(profile.t)
            jerks += list(profile.j)
            acc += list(profile.a)  # one entry more than phases: the end state
            vel += list(profile.v)
            pos += list(profile.p)
            h = np.array(durations)
            n = h.size
            starts = t + np.concatenate(([0.0], np.cumsum(h)))  # (n+1,): + the rest
            c = np.zeros((n + 1, 6))
            c[:, 2], c[:, 3], c[:, 4] = pos[: n + 1], vel[: n + 1], acc[: n + 1]
            c[:n, 5] = jerks[:n]
            c[n, 3:] = 0.0  # at rest after the profile (removes rounding)
            if end is not None:
                c[n, 2] = end[axis]
            c[0, 0], c[0, 1] = at_t[0][0, axis], at_t[1][0, axis]
            for i in range(n):  # carry the integrals across each segment
                c[i + 1, 0], c[i + 1, 1] = _polynomial(c[i], h[i])[:2]
            keep = self._starts[axis] < t  # what the new profile replaces goes
            keep[0] = True  # the first segment also covers all time before it
            self._starts[axis] = np.concatenate((self._starts[axis][keep], starts))
            self._coeffs[axis] = np.concatenate((self._coeffs[axis][keep], c))

    def prune(self, t: float) -> None:
        """Forget segments that end before t (never read again), and restart the first
        one kept at t, so the integrals stay small however long the path runs."""
        for axis in range(3):
            starts = self._starts[axis]
            first = max(int(np.searchsorted(starts, t, side="left")) - 1, 0)  # starts before t
            starts, coeffs = starts[first:].copy(), self._coeffs[axis][first:].copy()
            if starts[0] < t:
                coeffs[0] = _polynomial(coeffs[0], t - starts[0])
                starts[0] = t
            # Subtract the integrals' value and slope at t: constants and linear terms
            # of II cancel in the averages' second difference.
            ii0, i0 = coeffs[0, 0], coeffs[0, 1]
            coeffs[:, 0] -= ii0 + i0 * (starts - t)
            coeffs[:, 1] -= i0
            self._starts[axis], self._coeffs[axis] = starts, coeffs

    def evaluate(self, times: np.ndarray) -> tuple[np.ndarray, ...]:
        """(II, I, p, v, a, j), each (n, 3), at absolute ``times`` (n,)."""
        n = times.shape[0]
        coeffs = np.empty((6, n, 3))
        h = np.empty((n, 3))
        for axis in range(3):
            starts = self._starts[axis]
            idx = np.maximum(np.searchsorted(starts, times, side="right") - 1, 0)
            coeffs[:, :, axis] = self._coeffs[axis][idx].T
            h[:, axis] = times - starts[idx]
        return tuple(_polynomial(coeffs, h))


def _polynomial(c: np.ndarray, h):
    """Coefficients [II, I, p, v, a, j] (6, …) carried forward by h s (constant jerk)."""
    ii, i, p, v, a, j = c
    return np.array(
        [
            ii + h * (i + h * (p / 2 + h * (v / 6 + h * (a / 24 + h * j / 120)))),
            i + h * (p + h * (v / 2 + h * (a / 6 + h * j / 24))),
            p + h * (v + h * (a / 2 + h * j / 6)),
            v + h * (a + h * j / 2),
            a + h * j,
            j + np.zeros_like(h),
        ]
    )
