"""The simulated plant: nonlinear dynamics, actuator, disturbances, noise and faults.

One call of :meth:`Simulator.step` advances the truth by ``dt`` with the commanded
force held over the step. What happens to the command, in order:

    u ─► transport delay (FIFO of whole steps) ─► per-axis saturation
      ─► first-order lag ─► + force noise ─► plant (RK4, ``substeps`` per step)

The plant's step is CasADi's generated C, compiled on this machine, or CasADi's own
evaluation where no C compiler is found: the same bits either way (sim/integrator.py).
When no command comes, :meth:`Simulator.step_safe` steps under the rig's own safe
action (sim/safe_action.py): the inverted pole held upright, the hanging load braked.

The sphere feels the wind (constant force plus an Ornstein-Uhlenbeck gust) over
each step and the scheduled impulses at the start of the step they fall in.
After each step the state is checked; a fall, a state outside the coordinates'
domain or a non-finite state is a :class:`Fault`, after which the plant stays
frozen at its last good state while time goes on. The rails have end stops
(``travel_min``/``travel_max``): an end-effector that reaches one stops there, like
a carriage at a rail's end (its position clamped to the stop, its velocity zero),
with a ``travel_limit`` fault, whoever commanded it.

The sensors (sim/sensors.py) sample the truth after every step; :meth:`Simulator.measure`
returns the samples that arrive at the current step.

Randomness: ``SeedSequence(settings.seed)`` spawns three independent streams
(force noise, gust, sensor noise), so the same seed gives a bit-identical run and
the sensors never change the plant's trajectory.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from functools import cache
from typing import Literal

import casadi as ca
import numpy as np

import model
from model.sensors import Sample, Sensors
from sim.integrator import Backend, step_function
from sim.safe_action import SafeAction
from sim.sensors import SensorModel
from sim.settings import SimSettings

#: Event times within this fraction of a step of a step boundary count as on it
#: (k·dt is not exact in binary: 100 · 0.005 must be 0.5).
_TIME_TOLERANCE = 1e-9


#: The sphere's force on a windless step, N (never written to).
_NO_FORCE = np.zeros(3)
_NO_FORCE.flags.writeable = False

#: Why the simulator can stop integrating (see :class:`Fault`).
FaultKind = Literal["fall", "domain", "non_finite", "travel_limit"]


@dataclass(frozen=True)
class Fault:
    """Why the simulator stopped integrating.

    Attributes:
        t: sim time of detection (the end of the bad step), s.
        kind: ``"fall"`` (sway beyond fault_angle_deg), ``"domain"`` (pole at or
            beyond horizontal), ``"non_finite"`` (a NaN or inf in the state) or
            ``"travel_limit"`` (the end-effector reached an end stop of its rails).
        reason: human-readable, with the numbers.
    """

    t: float
    kind: FaultKind
    reason: str


def fault_of(x: np.ndarray, t: float, length: float, fault_angle: float) -> Fault | None:
    """The fault a state (10,) at time t (s) shows, or None if it is good.

    Checked in this order: non-finite, outside the domain (x_AB² + y_AB² ≥ l²),
    sway angle above ``fault_angle`` (rad). ``length`` is the pole length l, m.
    """
    if not np.all(np.isfinite(x)):
        bad = np.flatnonzero(~np.isfinite(x)).tolist()
        return Fault(t, "non_finite", f"state entries {bad} became non-finite at t = {t:.4f} s")
    offset = float(np.hypot(*x[model.SWAY]))
    if not offset < length:
        return Fault(
            t,
            "domain",
            f"sphere offset sqrt(x_AB²+y_AB²) = {offset:.6g} m reached the pole length "
            f"l = {length} m at t = {t:.4f} s: the pole is horizontal or beyond",
        )
    angle = float(model.sway_angle(x, length))
    if angle > fault_angle:
        return Fault(
            t,
            "fall",
            f"sway angle {np.degrees(angle):.2f}° exceeded fault_angle_deg = "
            f"{np.degrees(fault_angle):.2f}° at t = {t:.4f} s",
        )
    return None


@cache
def _impulse_function(truth: model.PlantParams) -> ca.Function:
    """(x (10,), P (3,) N·s on the sphere) -> x with q̇ += M⁻¹ J_Bᵀ P."""
    functions = model.casadi_functions(truth.configuration)
    p = ca.DM(truth.as_vector())
    x = ca.SX.sym("x", model.N_STATES)
    impulse = ca.SX.sym("P", 3)
    q, _ = model.q_qdot(x)
    dqd = ca.solve(functions.mass_matrix(q, p), functions.sphere_jacobian(q, p).T @ impulse)
    x_after = x + model.state_of(ca.DM.zeros(*dqd.shape), dqd)
    return ca.Function("sim_impulse", [x, impulse], [x_after], ["x", "P"], ["x_after"])


def _vector(value, n: int, name: str) -> np.ndarray:
    """``value`` as a finite float array of shape (n,), else ValueError naming ``name``."""
    try:
        v = np.array(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be {n} numbers (got {value!r})") from e
    if v.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) (got shape {v.shape})")
    if not all(map(math.isfinite, v.tolist())):  # a tenth of np.isfinite(v).all() here
        raise ValueError(f"{name} has a non-finite entry: {v.tolist()}")
    return v


class Simulator:
    """The simulated rig, stepped by its owner; pure (no clock, no I/O).

    Args:
        truth: the simulated plant's parameters (the shell passes
            ``settings.plant.apply(cfg.plant)``).
        settings: actuator, disturbances, noise, faults, seed, initial state.
        dt: step, s (> 0).
        sensors: the rig's sensors (default: perfect, the whole state every step).

    Raises:
        ValueError: dt not positive, or an initial state that is non-finite, outside
            the domain or already beyond the fault angle.
    """

    def __init__(
        self,
        truth: model.PlantParams,
        settings: SimSettings,
        dt: float,
        sensors: Sensors | None = None,
    ):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0 s (got {dt!r})")
        self._truth = truth
        self._settings = settings
        self._dt = float(dt)
        self._fault_angle = np.radians(settings.fault_angle_deg)
        x0 = settings.initial_state
        self._x = (
            np.zeros(model.N_STATES) if x0 is None else _vector(x0, model.N_STATES, "initial_state")
        )
        bad = fault_of(self._x, 0.0, truth.l, self._fault_angle)
        if bad is not None:
            raise ValueError(f"initial_state is not a good start ({bad.kind}): {bad.reason}")
        self._k = 0
        self._fault: Fault | None = None
        inf = np.full(3, np.inf)
        self._travel_min = -inf if settings.travel_min is None else np.array(settings.travel_min)
        self._travel_max = inf if settings.travel_max is None else np.array(settings.travel_max)
        if np.any(self._x[model.POS] < self._travel_min) or np.any(
            self._x[model.POS] > self._travel_max
        ):
            raise ValueError(
                f"initial_state's position {self._x[model.POS].tolist()} is outside the "
                f"travel {self._travel_min.tolist()} .. {self._travel_max.tolist()} m"
            )

        # Zero-copy evaluation of the step: the buffer reads and writes these arrays.
        step_fn, self._integrator = step_function(truth.configuration, settings.substeps)
        self._x_in = np.zeros(model.N_STATES)
        self._u_in = np.zeros(model.N_INPUTS)
        self._fs_in = np.zeros(3)
        self._x_out = np.zeros(model.N_STATES)
        self._step_args = (
            self._x_in,
            self._u_in,
            self._fs_in,
            np.array(truth.as_vector()),
            np.array([self._dt]),
        )
        self._buffer, self._evaluate = step_fn.buffer()
        for i, array in enumerate(self._step_args):
            self._buffer.set_arg(i, memoryview(array))
        self._buffer.set_res(0, memoryview(self._x_out))
        self._impulse_fn = _impulse_function(truth)
        # Cheap per-step checks; the exact ones run only when these cannot rule a fault
        # out. A sway offset below l·sin(fault angle), by a margin far above rounding, is
        # neither a fall nor outside the domain.
        self._clear_offset2 = (truth.l * math.sin(self._fault_angle) * (1 - 1e-9)) ** 2
        self._travel = tuple(zip(self._travel_min.tolist(), self._travel_max.tolist(), strict=True))
        self._bounded = any(math.isfinite(v) for limits in self._travel for v in limits)

        act = settings.actuator
        self._force_min = np.array(act.force_min, dtype=float)
        self._force_max = np.array(act.force_max, dtype=float)
        self._safe = SafeAction(truth, settings, self._dt)
        self._hold: np.ndarray | None = None
        initial_force = self.safe_force()  # the delay line and the lag start from it
        self._fifo = deque(
            [initial_force.copy() for _ in range(round(act.delay_s / self._dt))],
        )
        self._lag_state = np.clip(initial_force, self._force_min, self._force_max)
        # Exact over a step with the target s held: y(t) = s + (y0 − s)·exp(−t/τ), whose
        # end is s + (y0 − s)·decay and whose mean is s + (y0 − s)·(τ/dt)(1 − decay).
        self._lag_decay = np.exp(-self._dt / act.lag_s) if act.lag_s > 0 else 0.0
        self._lag_mean = act.lag_s / self._dt * (1.0 - self._lag_decay) if act.lag_s > 0 else 0.0
        self._applied = self._lag_state.copy()
        self._sphere_force = np.zeros(3)

        self._pending = [
            (imp.t, _vector(imp.impulse, 3, f"impulses[{i}].impulse"))
            for i, imp in sorted(enumerate(settings.impulses), key=lambda e: e[1].t)
        ]
        self._event_tolerance = _TIME_TOLERANCE * self._dt
        wind = settings.wind
        self._wind = np.array(wind.force, dtype=float)
        self._windy = bool(self._wind.any() or wind.gust_std > 0)
        self._wind_from = wind.start_s - self._event_tolerance
        self._gust: np.ndarray | None = None
        self._gust_decay = np.exp(-self._dt / wind.gust_time_s)

        self._force_rng, self._gust_rng, sensor_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(settings.seed).spawn(3)
        )
        self._force_std = np.array(settings.noise.force, dtype=float)
        self._noisy_force = bool(self._force_std.any())
        self._sensors = SensorModel(sensors or Sensors(), truth.l, self._dt, sensor_rng)
        self._sensors.observe(0.0, self._x)

    # -- read-outs ------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Sim time, s: k·dt. It keeps advancing after a fault."""
        return self._k * self._dt

    @property
    def k(self) -> int:
        """Steps taken (including no-op steps after a fault)."""
        return self._k

    @property
    def state(self) -> np.ndarray:
        """Copy of the true state (10,); after a fault, the last good state."""
        return self._x.copy()

    @property
    def integrator(self) -> Backend:
        """Where the plant's step runs: ``"compiled"`` (C built on this machine) or
        ``"casadi"`` (CasADi's virtual machine, where no C compiler is found); both give
        the same bits (sim/integrator.py)."""
        return self._integrator

    @property
    def fault(self) -> Fault | None:
        """The fault that stopped the integration, or None."""
        return self._fault

    @property
    def applied_force(self) -> np.ndarray:
        """Force on the end-effector over the last integrated step (3,), N: after delay,
        saturation, lag (its mean over the step) and noise. Before the first step, the
        lag's initial output (the initial safe force, saturated)."""
        return self._applied.copy()

    @property
    def sphere_force(self) -> np.ndarray:
        """Wind force on the sphere over the last integrated step (3,), N."""
        return self._sphere_force.copy()

    def measure(self) -> tuple[Sample, ...]:
        """The sensors' samples that arrive at the current step (each stamped with the
        time it was measured at); the same ones however often it is called."""
        return self._sensors.delivered

    @property
    def hold_point(self) -> np.ndarray | None:
        """Where the safe action holds the end-effector (3,), m: its position at the first
        of the current run of :meth:`step_safe` calls; None outside such a run."""
        return None if self._hold is None else self._hold.copy()

    def safe_force(self) -> np.ndarray:
        """The safe action for the current state (3,), N (sim/safe_action.py): the
        inverted pole's LQR about the upright rest at :attr:`hold_point` (at the current
        position outside a run of safe steps), saturated at the actuator's limits; for the
        hanging load, gravity compensation (m_e+m_s)·g on z (truth params) minus
        brake_gain · end-effector velocity."""
        hold = self._x[model.POS] if self._hold is None else self._hold
        return self._safe.force(self._x, hold)

    # -- actions --------------------------------------------------------------------
    def push(self, impulse) -> None:
        """Apply an impulse (3,) N·s (world frame) to the sphere now.

        Raises ValueError for a non-finite or wrong-shaped impulse. Ignored after a fault.
        """
        P = _vector(impulse, 3, "impulse")
        if self._fault is None:
            self._x = self._kick(self._x, P)

    def step(self, u) -> None:
        """Advance by dt holding the commanded force u (3,), N (total force, gravity
        not pre-compensated).

        After a fault this only advances t and k (the node keeps publishing the frozen
        state and the fault). Raises ValueError, with the state unchanged, for a
        non-finite or wrong-shaped u; huge finite values are saturated.
        """
        command = _vector(u, model.N_INPUTS, "force command u")
        self._hold = None
        self._advance(command)

    def step_safe(self) -> None:
        """Advance by dt under the safe action (:meth:`safe_force`), what the rig's drive
        does on its own while no command comes. The first of a run of these fixes the hold
        point at the end-effector's position then; the next :meth:`step` ends the run, its
        command simply replacing the safe action (nothing in the plant, the lag or the
        delay line is reset, and the safe action keeps no state to unwind)."""
        if self._hold is None:
            self._hold = self._x[model.POS].copy()
        self._advance(self.safe_force())

    # -- internals ------------------------------------------------------------------
    def _advance(self, command: np.ndarray) -> None:
        """Advance by dt with ``command`` (3,), N, entering the delay line (see :meth:`step`)."""
        if self._fault is not None:
            self._k += 1
            self._sensors.observe(self.t, self._x)
            return
        t_next = (self._k + 1) * self._dt
        applied, lag_end = self._actuate(self._fifo[0] if self._fifo else command)
        sphere_force = self._sphere_force_now()

        x_in = self._x_in
        x_in[:] = self._x
        while self._pending and self._pending[0][0] <= t_next + self._event_tolerance:
            x_in[:] = self._kick(x_in, self._pending.pop(0)[1])
        self._u_in[:] = applied
        self._fs_in[:] = sphere_force
        self._evaluate()

        self._k += 1
        self._fault = self._fault_of(self._x_out, t_next)
        if self._fault is not None:
            self._sensors.observe(self.t, self._x)
            return
        self._x = self._x_out.copy()
        self._sensors.observe(self.t, self._x)
        if self._fifo:
            self._fifo.popleft()
            self._fifo.append(command)
        self._lag_state = lag_end
        self._applied = applied
        self._sphere_force = sphere_force
        if self._gust is not None:
            self._advance_gust()

    def _actuate(self, delayed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(applied, lag_end) (3,), N, for the force ``delayed`` that leaves the delay line
        now: saturated, lagged (the lag's mean over the step and its end) and noisy."""
        target = delayed.clip(self._force_min, self._force_max)
        gap = self._lag_state - target
        lag_end = target + gap * self._lag_decay
        applied = target + gap * self._lag_mean
        if self._noisy_force:
            applied = applied + self._force_std * self._force_rng.standard_normal(3)
        return applied, lag_end

    def _sphere_force_now(self) -> np.ndarray:
        """The wind on the sphere over this step (3,), N."""
        if self._windy and self.t >= self._wind_from:
            return self._wind + self._gust_now()
        return _NO_FORCE

    def _fault_of(self, x_next: np.ndarray, t: float) -> Fault | None:
        """:func:`fault_of` and then the end stops for the step's end state ``x_next``,
        by cheap comparisons of its floats first."""
        v = x_next.tolist()
        x_ab, y_ab = v[model.SWAY]
        clear = all(map(math.isfinite, v)) and x_ab * x_ab + y_ab * y_ab < self._clear_offset2
        if not clear:
            fault = fault_of(x_next, t, self._truth.l, self._fault_angle)
            if fault is not None:
                return fault
        if self._bounded and not all(
            low <= p <= high for p, (low, high) in zip(v[model.POS], self._travel, strict=True)
        ):
            return self._end_stop(x_next, t)
        return None

    def _end_stop(self, x_next: np.ndarray, t: float) -> Fault | None:
        """A ``travel_limit`` fault if ``x_next`` is beyond an end stop; the plant then
        rests at the stop (position clamped, end-effector velocity zero)."""
        position = x_next[model.POS]
        beyond = (position < self._travel_min) | (position > self._travel_max)
        if not beyond.any():
            return None
        axis = int(np.flatnonzero(beyond)[0])
        x = x_next.copy()
        x[model.POS] = np.clip(position, self._travel_min, self._travel_max)
        x[model.VEL] = 0.0
        self._x = x
        return Fault(
            t,
            "travel_limit",
            f"the end-effector reached the {'xyz'[axis]} end stop at "
            f"{x[model.POS][axis]:.4g} m (travel {self._travel_min[axis]:.4g} .. "
            f"{self._travel_max[axis]:.4g} m) at t = {t:.4f} s, moving at "
            f"{x_next[model.VEL][axis]:.3g} m/s",
        )

    def _kick(self, x: np.ndarray, impulse: np.ndarray) -> np.ndarray:
        return np.array(self._impulse_fn(x, impulse)).reshape(-1)

    def _gust_now(self) -> np.ndarray:
        """The gust over this step (x, y horizontal; z none), N; started at its
        stationary distribution on the first windy step."""
        std = self._settings.wind.gust_std
        if std == 0:
            return np.zeros(3)
        if self._gust is None:
            self._gust = np.zeros(3)
            self._gust[:2] = std * self._gust_rng.standard_normal(2)
        return self._gust

    def _advance_gust(self) -> None:
        """Exact Ornstein-Uhlenbeck update over dt (stationary std kept)."""
        std = self._settings.wind.gust_std
        a = self._gust_decay
        self._gust[:2] = a * self._gust[:2] + std * np.sqrt(1 - a * a) * (
            self._gust_rng.standard_normal(2)
        )
