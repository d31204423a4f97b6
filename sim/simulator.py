"""The simulated plant: nonlinear dynamics, actuator, disturbances, noise and faults.

The truth is a pole of fixed length on a cartesian end-effector (``model.PlantParams``) or a
hoisting crane (``model.hoist.HoistParams``), each behind sim/plants.py's :class:`SimPlant`;
the state layout (10,) and the input (3,) are the same, so everything below holds for both
(the crane's input is the trolley's forces and the winch's, its ``POS`` [x_T, y_T, L]).

One call of :meth:`Simulator.step` advances the truth by ``dt`` with the command held
over the step. What happens to it, in order (sim/drives.py), with drives in force mode
(``actuator.mode``, the default) and in speed mode:

    u ─► transport delay (FIFO of whole steps) ─► per-axis saturation
      ─► first-order lag ─► + force noise ─► plant (RK4, ``substeps`` per step)
    v_sp ─► transport delay ─► plant with the drives' speed loops (sim/speed_drive.py)
      and their force noise inside the RK4 step

The plant's step is CasADi's generated C, compiled on this machine, or CasADi's own
evaluation where no C compiler is found: the same bits either way (sim/integrator.py).
When no command comes, :meth:`Simulator.step_safe` steps under the rig's own safe
action (sim/safe_action.py): the inverted pole held upright, the hanging load and the
crane braked (the crane's winch holding the rope).

The sphere (the load) feels the wind (constant force plus an Ornstein-Uhlenbeck gust) over
each step and the scheduled impulses at the start of the step they fall in, both through
the plant's load Jacobian.
After each step the state is checked; a fall, a state outside the coordinates'
domain or a non-finite state is a :class:`Fault` (with the crane's current rope length),
and so is the crane's slack rope (its tension at the step's end, under the step's force,
negative), after which the plant stays frozen at its last good state while time goes on.
The rails have end stops (``travel_min``/``travel_max``; the crane's z entry does not apply):
an end-effector or trolley that reaches one stops there, like a carriage at a rail's end
(its position clamped to the stop, its velocity zero), with a ``travel_limit`` fault,
whoever commanded it; the crane's rope at an end of the winch's range
(``length_min``/``length_max``) stops alike, with a ``winch_limit`` fault.

The sensors (sim/sensors.py) sample the truth after every step; :meth:`Simulator.measure`
returns the samples that arrive at the current step.

Randomness: ``SeedSequence(settings.seed)`` spawns three independent streams
(force noise, gust, sensor noise), so the same seed gives a bit-identical run and
the sensors never change the plant's trajectory.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

import model
from model.hoist import HoistParams
from model.sensors import Sample, Sensors
from sim.drives import Drive, make_drive
from sim.faults import Fault, FaultKind, fault_of
from sim.integrator import Backend
from sim.plants import SimPlant, sim_plant
from sim.safe_action import SafeAction
from sim.sensors import SensorModel
from sim.settings import SimSettings

#: Event times within this fraction of a step of a step boundary count as on it
#: (k·dt is not exact in binary: 100 · 0.005 must be 0.5).
_TIME_TOLERANCE = 1e-9


#: The sphere's force on a windless step, N (never written to).
_NO_FORCE = np.zeros(3)
_NO_FORCE.flags.writeable = False

#: Re-exported from sim/faults.py, their home.
__all__ = ["Fault", "FaultKind", "Simulator", "fault_of"]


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
        truth: the simulated plant's parameters: a ``model.PlantParams`` (the pole of fixed
            length) or a ``model.hoist.HoistParams`` (the hoisting crane; it needs an
            ``initial_state``, its rope length having no default). The shell passes
            ``settings.plant.apply(cfg.plant)``.
        settings: actuator, disturbances, noise, faults, seed, initial state.
        dt: step, s (> 0).
        sensors: the rig's sensors (default: perfect, the whole state every step).

    Raises:
        ValueError: dt not positive, or an initial state that is missing (the crane's),
            non-finite, outside the domain, already beyond the fault angle or beyond an
            end stop.
        TypeError: a truth of neither type.
    """

    def __init__(
        self,
        truth: model.PlantParams | HoistParams,
        settings: SimSettings,
        dt: float,
        sensors: Sensors | None = None,
    ):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a finite number > 0 s (got {dt!r})")
        self._settings = settings
        self._dt = float(dt)
        self._plant: SimPlant = sim_plant(truth, math.radians(settings.fault_angle_deg))
        x0 = settings.initial_state
        self._x = (
            self._plant.rest_state() if x0 is None else _vector(x0, model.N_STATES, "initial_state")
        )
        bad = self._plant.fault_of(self._x, 0.0)
        if bad is not None:
            raise ValueError(f"initial_state is not a good start ({bad.kind}): {bad.reason}")
        self._k = 0
        self._fault: Fault | None = None
        self._travel_min, self._travel_max = self._plant.end_stops(
            settings.travel_min, settings.travel_max
        )
        if np.any(self._x[model.POS] < self._travel_min) or np.any(
            self._x[model.POS] > self._travel_max
        ):
            raise ValueError(
                f"initial_state's position {self._x[model.POS].tolist()} is outside the "
                f"travel {self._travel_min.tolist()} .. {self._travel_max.tolist()} m"
            )

        self._travel = tuple(zip(self._travel_min.tolist(), self._travel_max.tolist(), strict=True))
        self._bounded = any(math.isfinite(v) for limits in self._travel for v in limits)
        what = "force" if settings.actuator.mode == "force" else "speed setpoint"
        self._command_name = f"{what} command u"

        force_rng, self._gust_rng, sensor_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(settings.seed).spawn(3)
        )
        self._safe = SafeAction(self._plant, settings, self._dt)
        self._hold: np.ndarray | None = None
        initial = self.safe_force()  # the delay line and the drive start from it
        self._fifo = deque(
            [initial.copy() for _ in range(round(settings.actuator.delay_s / self._dt))],
        )
        self._drive: Drive = make_drive(
            self._plant, settings, self._dt, force_rng, (self._x.copy(), initial)
        )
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

        self._sensors = SensorModel(sensors or Sensors(), self._plant.length, self._dt, sensor_rng)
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
        return self._drive.integrator

    @property
    def fault(self) -> Fault | None:
        """The fault that stopped the integration, or None."""
        return self._fault

    @property
    def applied_force(self) -> np.ndarray:
        """Force on the end-effector (the crane's trolley and winch) over the last integrated
        step (3,), N. In speed mode, the drive's force (the speed loop's, saturated, plus
        noise) averaged over the step; before the first step, its force at the initial state
        under the initial safe command. In force mode: after delay,
        saturation, lag (its mean over the step) and noise. Before the first step, the
        lag's initial output (the initial safe force, saturated)."""
        return self._drive.applied

    @property
    def sphere_force(self) -> np.ndarray:
        """Wind force on the sphere (the load) over the last integrated step (3,), N."""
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
        """The safe action's command for the current state (3,) (sim/safe_action.py): the
        inverted pole's LQR about the upright rest at :attr:`hold_point` (at the current
        position outside a run of safe steps); for the hanging load, gravity compensation
        (m_e+m_s)·g on z (truth params) minus brake_gain · end-effector velocity; for the
        crane, the winch's hold −m_s·g on L minus brake_gain · (trolley velocity, L̇);
        forces in N saturated at the actuator's limits. In speed mode, setpoints in m/s:
        zero for the brakes, the LQR's for the inverted pole."""
        hold = self._x[model.POS] if self._hold is None else self._hold
        return self._safe.command(self._x, hold)

    # -- actions --------------------------------------------------------------------
    def push(self, impulse) -> None:
        """Apply an impulse (3,) N·s (world frame) to the sphere now.

        Raises ValueError for a non-finite or wrong-shaped impulse. Ignored after a fault.
        """
        P = _vector(impulse, 3, "impulse")
        if self._fault is None:
            self._x = self._kick(self._x, P)

    def step(self, u) -> None:
        """Advance by dt holding the command u (3,): in force mode the force, N (total
        force, gravity not pre-compensated); in speed mode (``actuator.mode``) the axes'
        speed setpoints, m/s.

        After a fault this only advances t and k (the node keeps publishing the frozen
        state and the fault). Raises ValueError, with the state unchanged, for a
        non-finite or wrong-shaped u; huge finite forces are saturated.
        """
        command = _vector(u, model.N_INPUTS, self._command_name)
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
        """Advance by dt with ``command`` (3,) entering the delay line (see :meth:`step`)."""
        if self._fault is not None:
            self._k += 1
            self._sensors.observe(self.t, self._x)
            return
        t_next = (self._k + 1) * self._dt
        sphere_force = self._sphere_force_now()
        x = self._x
        while self._pending and self._pending[0][0] <= t_next + self._event_tolerance:
            x = self._kick(x, self._pending.pop(0)[1])
        x_next = self._drive.step(x, self._fifo[0] if self._fifo else command, sphere_force)

        self._k += 1
        self._fault = self._fault_of(x_next, t_next) or self._plant.rope_fault(
            x_next, self._drive.end_force, sphere_force, t_next
        )
        if self._fault is not None:
            self._sensors.observe(t_next, self._x)
            return
        self._x = x_next.copy()
        self._sensors.observe(t_next, self._x)
        if self._fifo:
            self._fifo.popleft()
            self._fifo.append(command)
        self._drive.commit()
        self._sphere_force = sphere_force
        if self._gust is not None:
            self._advance_gust()

    def _sphere_force_now(self) -> np.ndarray:
        """The wind on the sphere over this step (3,), N."""
        if self._windy and self.t >= self._wind_from:
            return self._wind + self._gust_now()
        return _NO_FORCE

    def _fault_of(self, x_next: np.ndarray, t: float) -> Fault | None:
        """The plant's faults (non-finite, domain, fall) and then the end stops for the
        step's end state ``x_next``, by cheap comparisons of its floats first."""
        v = x_next.tolist()
        if not (all(map(math.isfinite, v)) and self._plant.clear(v)):
            fault = self._plant.fault_of(x_next, t)
            if fault is not None:
                return fault
        if self._bounded:
            (low_0, high_0), (low_1, high_1), (low_2, high_2) = self._travel
            p_0, p_1, p_2 = v[model.POS]
            if not (low_0 <= p_0 <= high_0 and low_1 <= p_1 <= high_1 and low_2 <= p_2 <= high_2):
                return self._end_stop(x_next, t)
        return None

    def _end_stop(self, x_next: np.ndarray, t: float) -> Fault | None:
        """A ``travel_limit`` (or the crane's ``winch_limit``) fault if ``x_next`` is beyond
        an end stop; the plant then rests at the stop (position clamped, the actuated
        coordinates' velocity zero)."""
        position = x_next[model.POS]
        beyond = (position < self._travel_min) | (position > self._travel_max)
        if not beyond.any():
            return None
        index = int(np.flatnonzero(beyond)[0])
        axis = self._plant.axes[index]
        x = x_next.copy()
        x[model.POS] = np.clip(position, self._travel_min, self._travel_max)
        x[model.VEL] = 0.0
        self._x = x
        return Fault(
            t,
            axis.kind,
            f"{axis.who} reached the {axis.name} end stop at "
            f"{x[model.POS][index]:.4g} m ({axis.travel} {self._travel_min[index]:.4g} .. "
            f"{self._travel_max[index]:.4g} m) at t = {t:.4f} s, moving at "
            f"{x_next[model.VEL][index]:.3g} m/s",
        )

    def _kick(self, x: np.ndarray, impulse: np.ndarray) -> np.ndarray:
        return self._plant.kick(x, impulse)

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
