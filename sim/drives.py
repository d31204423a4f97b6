"""The drive between the command and the plant, and the plant's step through it: one class
per ``ActuatorSettings.mode``.

- :class:`ForceDrive` (``"force"``): the command is the axes' forces, N; saturated at the
  force limits, lagged (first order, exact over the step with the target held), noisy, and
  held over the step.
- :class:`SpeedDrive` (``"speed"``): the command is the axes' speed setpoints, m/s, held over
  the step; the drive's own speed loop (sim/speed_drive.py) runs inside the step, its force
  varying with the state; its force noise is held over the step.

Both step the plant through sim/integrator.py (compiled C or CasADi) by zero-copy buffers.
:meth:`Drive.step` integrates one step and keeps what it would change; the caller, having
found the step good, makes it count with :meth:`Drive.commit` (a faulty step changes nothing).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np

import model
from sim.integrator import Backend, step_function
from sim.plants import SimPlant
from sim.settings import SimSettings
from sim.speed_drive import drive_force, drive_vector


class Drive(ABC):
    """One rig's drive and plant step.

    Args:
        plant: the simulated plant.
        settings: the sim's settings (``actuator``, ``noise``, ``substeps``).
        dt: the step, s.
        rng: the force noise's random stream.
        start: the state (10,) and the command (3,) the drive starts from (the lag's and
            the delay line's initial command).

    Attributes:
        integrator: where the step runs (sim/integrator.py).
    """

    integrator: Backend

    def __init__(self, plant: SimPlant, settings: SimSettings, dt: float, rng, start):
        self._dt = dt
        self._rng = rng
        self._force_std = np.array(settings.noise.force, dtype=float)
        self._noisy = bool(self._force_std.any())
        mode = settings.actuator.mode
        function, self.integrator = step_function(plant.kind, settings.substeps, mode)
        self._buffer, self._evaluate = function.buffer()
        self._pending: tuple = ()

    def _bind(self, args, results) -> None:
        """Point the step's buffer at these arrays (kept here: the buffer does not own them)."""
        self._bound = (args, results)
        for i, array in enumerate(args):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(results):
            self._buffer.set_res(i, memoryview(array))

    def _noise(self) -> np.ndarray:
        """This step's force noise (3,) N (with noise configured: ``_noisy``)."""
        return self._force_std * self._rng.standard_normal(3)

    @abstractmethod
    def step(self, x: np.ndarray, command: np.ndarray, f_s: np.ndarray) -> np.ndarray:
        """Integrate one step from state x (10,) with ``command`` (3,) leaving the delay line
        and the load force f_s (3,) N held; the end state (10,) (a buffer: copy to keep)."""

    @property
    @abstractmethod
    def applied(self) -> np.ndarray:
        """The force (3,) N on the actuated coordinates over the last committed step (before
        any, the drive's force at the start); a new array."""

    @property
    @abstractmethod
    def end_force(self) -> Sequence[float]:
        """The drive's force (3 floats) N at the end of the last :meth:`step` (read only)."""

    @abstractmethod
    def commit(self) -> None:
        """Make the last :meth:`step` count: its force becomes :attr:`applied`."""


class ForceDrive(Drive):
    """Force mode: saturation, first-order lag (``lag_s``), noise, then the plant.

    The few operations per axis run on Python floats, several times cheaper than numpy's on
    arrays of three, and the same IEEE operations in the same order: the same bits.
    """

    def __init__(self, plant: SimPlant, settings: SimSettings, dt: float, rng, start):
        super().__init__(plant, settings, dt, rng, start)
        act = settings.actuator
        self._limits = tuple(
            (float(low), float(high))
            for low, high in zip(act.force_min, act.force_max, strict=True)
        )
        lag_s = act.lag_s
        self._lag_state = _clipped(start[1].tolist(), self._limits)
        # Exact over a step with the target s held: y(t) = s + (y0 − s)·exp(−t/τ), whose
        # end is s + (y0 − s)·decay and whose mean is s + (y0 − s)·(τ/dt)(1 − decay).
        decay = np.exp(-dt / lag_s) if lag_s > 0 else 0.0
        self._lag_decay = float(decay)
        self._lag_mean = float(lag_s / dt * (1.0 - decay)) if lag_s > 0 else 0.0
        self._applied = self._lag_state
        self._x_in = np.zeros(model.N_STATES)
        self._u_in = np.zeros(model.N_INPUTS)
        self._fs_in = np.zeros(3)
        self._x_out = np.zeros(model.N_STATES)
        args = (self._x_in, self._u_in, self._fs_in, plant.p, np.array([dt]))
        self._bind(args, (self._x_out,))

    def step(self, x: np.ndarray, command: np.ndarray, f_s: np.ndarray) -> np.ndarray:
        """The force ``command`` saturated, lagged (the lag's mean over the step) and noisy,
        held over the step."""
        decay, mean = self._lag_decay, self._lag_mean
        target = _clipped(command.tolist(), self._limits)
        gap = [y0 - s for y0, s in zip(self._lag_state, target, strict=True)]
        lag_end = [s + g * decay for s, g in zip(target, gap, strict=True)]
        applied = [s + g * mean for s, g in zip(target, gap, strict=True)]
        if self._noisy:
            applied = [a + n for a, n in zip(applied, self._noise().tolist(), strict=True)]
        self._x_in[:] = x
        self._u_in[:] = applied
        self._fs_in[:] = f_s
        self._evaluate()
        self._pending = (applied, lag_end)
        return self._x_out

    @property
    def applied(self) -> np.ndarray:
        return np.array(self._applied)

    @property
    def end_force(self) -> Sequence[float]:
        """The force held over the step (constant in force mode)."""
        return self._pending[0]

    def commit(self) -> None:
        self._applied, self._lag_state = self._pending


class SpeedDrive(Drive):
    """Speed mode: the setpoint held over the step, the speed loop and its noise inside it."""

    def __init__(self, plant: SimPlant, settings: SimSettings, dt: float, rng, start):
        super().__init__(plant, settings, dt, rng, start)
        n, nu = model.N_STATES, model.N_INPUTS
        self._z_in = np.zeros(n + nu)
        self._v_in = np.zeros(nu)
        self._w_in = np.zeros(nu)
        self._fs_in = np.zeros(3)
        self._z_out = np.zeros(n + nu)
        self._u_end = np.zeros(nu)
        self._drive = drive_vector(settings.actuator)
        args = (self._z_in, self._v_in, self._w_in, self._fs_in, plant.p, self._drive)
        self._bind((*args, np.array([dt])), (self._z_out, self._u_end))
        self._n = n
        x0, command, zero = *start, np.zeros(3)  # the force at the start: no noise, no wind
        u0 = drive_force(plant.kind)(x0, command, zero, zero, plant.p, self._drive)
        self._applied = np.array(u0).reshape(-1)

    def step(self, x: np.ndarray, command: np.ndarray, f_s: np.ndarray) -> np.ndarray:
        """The setpoints ``command`` held over the step, the force noise too; the applied
        force is the drive's mean over the step (its RK4 quadrature). The force integral's
        start (``z_in``'s last 3) and, without noise, the noise stay the zeros they were
        made."""
        self._z_in[: self._n] = x
        self._v_in[:] = command
        if self._noisy:
            self._w_in[:] = self._noise()
        self._fs_in[:] = f_s
        self._evaluate()
        self._pending = (self._z_out[self._n :] / self._dt,)
        return self._z_out[: self._n]

    @property
    def applied(self) -> np.ndarray:
        return self._applied.copy()

    @property
    def end_force(self) -> np.ndarray:
        """The drive's force at the step's end state."""
        return self._u_end

    def commit(self) -> None:
        (self._applied,) = self._pending


def _clipped(values: list[float], limits: tuple[tuple[float, float], ...]) -> list[float]:
    """``values`` clipped to their (low, high) ``limits`` as numpy's ``clip`` does it
    (max, then min, a tie giving the bound: the same bits, signed zeros too)."""
    out = []
    for v, (low, high) in zip(values, limits, strict=True):
        v = v if v > low else low
        out.append(v if v < high else high)
    return out


def make_drive(plant: SimPlant, settings: SimSettings, dt: float, rng, start) -> Drive:
    """The :class:`Drive` of ``settings.actuator.mode`` (arguments: :class:`Drive`'s)."""
    kind = ForceDrive if settings.actuator.mode == "force" else SpeedDrive
    return kind(plant, settings, dt, rng, start)
