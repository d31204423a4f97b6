"""Jerk-limited end-effector reference from Ruckig, sampled over the MPC horizon.

Only Ruckig's state-to-state calculation is used: the community build sends
``intermediate_positions`` to a remote service, and a control loop must never
make a network call. Ruckig's position limits are a Pro feature, so the
workspace is enforced here: a target outside it, or a trajectory whose
position extrema leave it, is rejected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from controller.settings import Limits, ReferenceLimits


class TargetError(ValueError):
    """A target the controller refuses (outside the workspace, malformed, unreachable)."""


@dataclass(frozen=True)
class ReferenceSamples:
    """The reference on the horizon grid t0 + k·dt, k = 0..N.

    Attributes:
        position, velocity, acceleration, jerk: (N+1, 3) in m, m/s, m/s², m/s³.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


class Reference:
    """A 3-DoF jerk-limited reference that replans from its own current state.

    Args:
        limits: default per-axis velocity, acceleration and jerk limits.
        workspace: the box targets and trajectories must stay in.
        position: where the reference starts, at rest, (3,) m.
        t: the time it starts, s.
        max_horizontal_accel: the largest horizontal acceleration a move may ask for,
            m/s² (None: no cap). The controller sets it so that the feed-forward sway
            (x_AB = ±l·a/g) stays inside the sway limit and the feed-forward force
            inside the force limit. Each move caps x and y at this times the move's
            direction cosines.
    """

    def __init__(
        self,
        limits: ReferenceLimits,
        workspace: Limits,
        position,
        t: float = 0.0,
        max_horizontal_accel: float | None = None,
    ):
        self._otg = Ruckig(3)
        self._max_horizontal_accel = max_horizontal_accel
        self._limits = limits
        self._workspace = workspace
        self._trajectory: Trajectory | None = None
        self._t_start = t
        self._target = np.asarray(position, dtype=float).copy()
        self._segments: _Segments | None = None
        #: Increments whenever the trajectory changes (for callers' caches).
        self.version = 0

    @property
    def target(self) -> np.ndarray:
        """Where the reference ends, (3,) m."""
        return self._target.copy()

    def end_time(self) -> float:
        """The time the current trajectory reaches its target at rest, s."""
        if self._trajectory is None:
            return self._t_start
        return self._t_start + self._trajectory.duration

    def duration(self) -> float:
        """The current trajectory's duration, s (0 when at rest)."""
        return 0.0 if self._trajectory is None else self._trajectory.duration

    def retune(
        self, limits: ReferenceLimits, workspace: Limits, max_horizontal_accel: float | None = None
    ) -> None:
        """New default limits for the next target (the running move keeps its own)."""
        self._limits = limits
        self._workspace = workspace
        self._max_horizontal_accel = max_horizontal_accel

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration), each (3,), at time t."""
        if self._trajectory is None or t >= self.end_time():
            return self._target.copy(), np.zeros(3), np.zeros(3)
        p, v, a = self._trajectory.at_time(max(0.0, t - self._t_start))
        return np.array(p), np.array(v), np.array(a)

    def reset(self, t: float, position, velocity=(0.0, 0.0, 0.0)) -> None:
        """Restart from a measured state, so that resuming control has no jump.

        The reference starts at the measured position and velocity and brakes to
        rest under its jerk limits; it then holds where it stopped.
        """
        position = np.asarray(position, dtype=float).reshape(3)
        velocity = np.asarray(velocity, dtype=float).reshape(3)
        self._trajectory = None
        self._t_start = t
        self._target = position.copy()
        if np.any(velocity != 0.0):
            inp = self._input(position, velocity, np.zeros(3), self._limits)
            inp.control_interface = ControlInterface.Velocity
            inp.target_velocity = [0.0, 0.0, 0.0]
            self._trajectory = self._run(inp, "a stop from the measured state")
            self._target = np.array(self._trajectory.at_time(self._trajectory.duration)[0])
        self._invalidate()

    def set_target(self, t: float, position, limits: ReferenceLimits | None = None) -> float:
        """Replan from the reference's state at ``t`` to ``position`` at rest.

        Args:
            t: now, s.
            position: target (3,) m, inside the workspace.
            limits: optional per-move limits (default: the configured ones).

        Returns:
            The new trajectory's duration, s.

        Raises:
            TargetError: the target is not 3 finite numbers, lies outside the
                workspace, or its trajectory would leave it.
        """
        target = self.check_target(position)
        p, v, a = self.at(t)
        trajectory = self._calculate(
            p, v, a, target, self._capped(limits or self._limits, target - p)
        )
        self._check_extrema(trajectory)
        self._trajectory = trajectory
        self._t_start = t
        self._target = target
        self._invalidate()
        return trajectory.duration

    def check_target(self, position) -> np.ndarray:
        """``position`` as a (3,) array if it is 3 finite numbers inside the workspace.

        Raises:
            TargetError: otherwise, saying which axis is out and by how much.
        """
        target = np.asarray(position, dtype=float).reshape(-1)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise TargetError(f"target position must be 3 finite numbers (got {position!r})")
        self._check_inside(target, "target")
        return target

    def sample(self, t0: float, dt: float, n: int) -> ReferenceSamples:
        """The reference at t0 + k·dt for k = 0..n, exact (jerk is the profile's own).

        The first call on a trajectory evaluates it, vectorised, on the whole grid
        t_start + j·dt up to its end plus n samples; later calls on that grid (the
        control loop's, one dt apart) are slices of it. Off the grid it evaluates
        the n + 1 samples directly.
        """
        if self._segments is None or t0 >= self.end_time():
            pos = np.tile(self._target, (n + 1, 1))
            zeros = np.zeros((n + 1, 3))
            return ReferenceSamples(pos, zeros, zeros, zeros)
        j = (t0 - self._t_start) / dt
        k = round(j)
        if abs(j - k) > 1e-6 or k < 0:
            return self._segments.evaluate(t0 - self._t_start + dt * np.arange(n + 1))
        grid = self._grid
        if grid is None or grid[0] != dt or k + n + 1 > grid[1].position.shape[0]:
            count = int(np.ceil(self.duration() / dt)) + n + 2
            grid = (dt, self._segments.evaluate(dt * np.arange(max(count, k + n + 1))))
            self._grid = grid
        g = grid[1]
        end = k + n + 1
        return ReferenceSamples(
            g.position[k:end], g.velocity[k:end], g.acceleration[k:end], g.jerk[k:end]
        )

    # -- internals ----------------------------------------------------------------
    def _invalidate(self) -> None:
        self.version += 1
        self._grid: tuple[float, ReferenceSamples] | None = None
        self._segments = None if self._trajectory is None else _Segments(self._trajectory)

    def _capped(self, limits: ReferenceLimits, move: np.ndarray) -> ReferenceLimits:
        """``limits`` with x/y accelerations capped so |a_xy| stays below max_horizontal_accel.

        Per axis the cap is max_horizontal_accel·|d_i| for the move's horizontal direction d
        (floored at 10 % of max_horizontal_accel so a replan can still brake the other axis):
        then |a_xy| <= max_horizontal_accel whatever Ruckig's synchronisation does.
        """
        if self._max_horizontal_accel is None:
            return limits
        horizontal = np.hypot(move[0], move[1])
        d = np.abs(move[:2]) / horizontal if horizontal > 1e-9 else np.ones(2) / np.sqrt(2)
        caps = np.maximum(d, 0.1) * self._max_horizontal_accel
        acc = list(limits.acceleration)
        acc[0], acc[1] = (min(acc[i], caps[i]) for i in range(2))
        return ReferenceLimits(limits.velocity, tuple(acc), limits.jerk)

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
        result = self._otg.calculate(inp, trajectory)
        if result not in (Result.Working, Result.Finished):
            raise TargetError(f"Ruckig could not plan {what}: {result}")
        return trajectory

    def _calculate(self, p, v, a, target, limits: ReferenceLimits) -> Trajectory:
        inp = self._input(p, v, a, limits)
        inp.target_position = list(target)
        return self._run(inp, f"to {list(target)}")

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
        for axis, bound, low, high in zip("xyz", trajectory.position_extrema, lo, hi, strict=True):
            if bound.min < low - 1e-9 or bound.max > high + 1e-9:
                raise TargetError(
                    f"the trajectory to this target would leave the workspace on {axis}: "
                    f"it spans [{bound.min:.4g}, {bound.max:.4g}], the workspace [{low}, {high}]"
                )


class _Segments:
    """A Ruckig trajectory as constant-jerk segments per axis, for vectorised sampling."""

    def __init__(self, trajectory: Trajectory):
        starts, p0, v0, a0, jerk = [], [], [], [], []
        for profile in trajectory.profiles[0]:
            t, j, a, v, p = [], [], [], [], []
            for pre in (profile.brake, profile.accel):
                if pre.duration > 0:
                    t += list(pre.t)
                    j += list(pre.j)
                    a += list(pre.a)
                    v += list(pre.v)
                    p += list(pre.p)
            t += list(profile.t)
            j += list(profile.j)
            a += list(profile.a[:-1])
            v += list(profile.v[:-1])
            p += list(profile.p[:-1])
            starts.append(np.concatenate(([0.0], np.cumsum(t)[:-1])))
            p0.append(p)
            v0.append(v)
            a0.append(a)
            jerk.append(j)
        # One sorted array for all three axes: axis i's times are offset by i·span.
        span = trajectory.duration + 1.0
        self._offsets = (np.arange(3) * span)[:, None]
        self._starts = (np.array(starts) + self._offsets).ravel()
        self._coeffs = np.stack(
            [np.ravel(p0), np.ravel(v0), np.ravel(a0), np.ravel(jerk)], axis=1
        )  # (3·S, 4): p, v, a, j at each segment's start
        self.duration = trajectory.duration

    def evaluate(self, tau: np.ndarray) -> ReferenceSamples:
        """Samples at times ``tau`` (n,) s since the trajectory's start."""
        n = tau.shape[0]
        tau_c = np.minimum(np.maximum(tau, 0.0), self.duration)
        query = (tau_c + self._offsets).ravel()
        idx = np.searchsorted(self._starts, query, side="right") - 1
        h = query - self._starts[idx]
        p0, v0, a0, j = self._coeffs[idx].T
        acc = a0 + j * h
        vel = v0 + h * (a0 + 0.5 * j * h)
        pos = p0 + h * (v0 + h * (0.5 * a0 + j * h / 6.0))
        jerk = np.where(np.tile(tau, 3) >= self.duration, 0.0, j)
        return ReferenceSamples(
            pos.reshape(3, n).T, vel.reshape(3, n).T, acc.reshape(3, n).T, jerk.reshape(3, n).T
        )
