"""The forces sent and the command delay the step compensates.

A force sent at period k acts from period k + d on. The step therefore feeds the
estimator the force that acts now (sent d periods ago) and predicts the state over the
d forces still in flight, so that its own force is computed for the state in which it
will act. d is told (``delay.steps``, :meth:`CommandDelay.set_steps`) or, with
``delay.identify`` and a velocity measured at every period, measured
(controller/delay.py; in C: controller/delay_kernel.py).
"""

from __future__ import annotations

import collections
import math

import numpy as np

from controller.delay import DelayIdentifier
from controller.delay_kernel import CompiledIdentifier
from controller.delay_kernel import load as load_kernel
from controller.estimator import MAX_HISTORY
from controller.settings import ControllerSettings
from model.sensors import Channel, Sample

#: Where the delay's identification runs each period: ``"compiled"``, in C
#: (controller/delay.c, :mod:`controller.delay_kernel`; :meth:`CommandDelay.update` 6 µs
#: of the step for 15) where a C compiler is found, else in numpy; or ``"numpy"``,
#: :class:`DelayIdentifier`, the reference (the same arithmetic: the same delays, the
#: correlations to rounding). Read as a :class:`CommandDelay` is made.
IDENTIFY_BACKEND = "compiled"


class CommandDelay:
    """The forces sent, newest first, and the delay in control periods.

    Args:
        settings: the controller's settings (its ``delay`` and ``dt``).
        measured: the rig's measured channels by name (``Sensors.measured()``).
        A, B: the model's discretisation at dt (10, 10), (10, 3), for the identification.
        u_op: the force at equilibrium (3,) N: the forces "sent" before the first step.

    Attributes:
        sent: the forces sent, one per control period (3,) N each, newest first, as far
            back as the filter's history and the longest delay reach: the estimator's
            input, the prediction over the delay and its measurement read them.
        floor: the least delay to compensate, control periods: the link's, measured from
            its round trips (:meth:`set_floor`).
        ahead: the forces (m, 3) N the last command carried ahead of its own (see
            :meth:`controller.mpc.AntiSwayController.forces_ahead`); None if none.
    """

    def __init__(
        self,
        settings: ControllerSettings,
        measured: dict[str, Channel],
        A: np.ndarray,
        B: np.ndarray,
        u_op: np.ndarray,
    ):
        delay, dt = settings.delay, settings.dt
        max_steps = max(delay.steps, math.ceil(delay.max_s / dt - 1e-9))
        self._identifier = (
            _identifier(A, B, dt, max_steps, delay.steps)
            if delay.identify and _every_period(measured, dt)
            else None
        )
        self._base = delay.steps  # told or identified
        self.floor = 0
        self._max_steps = max_steps
        self._t: float | None = None  # the step's time, s (set as it begins)
        self.ahead: np.ndarray | None = None
        kept = MAX_HISTORY + max_steps + 2
        self.sent: collections.deque[np.ndarray] = collections.deque(
            [u_op.copy() for _ in range(kept)], maxlen=kept
        )

    def set_steps(self, steps: int) -> None:
        """Compensate ``steps`` control periods (at most the longest delay kept); with
        ``delay.identify`` the measured delay replaces it when the data disagree."""
        if steps < 0:
            raise ValueError(f"delay steps must be >= 0 (got {steps})")
        steps = min(steps, self._max_steps)
        self._base = steps
        if self._identifier is not None:
            self._identifier.steps = steps

    def set_floor(self, steps: int) -> None:
        """Compensate at least ``steps`` control periods from now on (at most
        the longest delay kept): the whole periods a command takes to reach the rig, from
        the link's round trips, which no response of the plant may hide (the rig plays a
        late command's period from the plan of the one before it, so a delay of the link
        alone barely shows in the response the measurement correlates)."""
        if steps < 0:
            raise ValueError(f"delay steps must be >= 0 (got {steps})")
        self.floor = min(steps, self._max_steps)

    @property
    def steps(self) -> int:
        """The delay compensated now, control periods: the told or measured one, at least
        :attr:`floor`."""
        return max(self._base, self.floor)

    def advance(self, t: float, dt: float) -> None:
        """A step at t s (control period dt s) begins: for each period since the last
        step that had none (a state the loop did not answer), the rig played the next
        force the last command carried ahead (:attr:`ahead`), or held its last one, so
        that force is in the forces sent (they are one per period: the filter's input
        and the prediction over the delay read them so)."""
        last, self._t = self._t, t
        ahead, self.ahead = self.ahead, None
        skipped = 0 if last is None else round((t - last) / dt) - 1
        if skipped <= 0:
            return
        for i in range(min(skipped, len(self.sent))):
            played = self.sent[0] if ahead is None else ahead[min(i, len(ahead) - 1)]
            self.sent.appendleft(played.copy())
        if self._identifier is not None:
            self._identifier.skipped()

    def update(self, t: float, dt: float, samples, x: np.ndarray, forces_act: bool) -> int:
        """The delay to compensate in the step at t s (control period dt s), measured from
        its samples and its state estimate x (10,) when it is identified (at least
        :attr:`floor`); a force that does not act on the rig (``forces_act`` False) says
        nothing of the delay."""
        if self._identifier is not None:
            velocity = _velocity_at(t, dt, samples) if forces_act else None
            self._base = self._identifier.update(velocity, x, self.sent)
        return self.steps

    def acting(self, t: float, dt: float) -> np.ndarray:
        """The force (3,) N that acted over the control period ending at t s with the
        delay compensated now, during the step that began last (:meth:`advance`): the
        one sent ``steps`` periods before that period (the forces sent are one per
        period; older than those kept: the oldest)."""
        back = round((self._t - t) / dt) + self.steps
        return self.sent[min(back, len(self.sent) - 1)]

    def in_flight(self) -> np.ndarray:
        """The forces (d, 3) N sent in the last d = steps periods, oldest first: they act
        before the one the step computes."""
        return np.array([self.sent[i] for i in range(self.steps - 1, -1, -1)])

    def restart(self, u: np.ndarray) -> None:
        """Forget the forces sent (stale after a gap): each becomes u (3,) N."""
        for sent in self.sent:
            sent[:] = u
        self._t = None


def _identifier(
    A: np.ndarray, B: np.ndarray, dt: float, max_steps: int, steps: int
) -> DelayIdentifier | CompiledIdentifier:
    """The delay's identifier (its arguments: :class:`controller.delay.DelayIdentifier`'s),
    its update in C where :data:`IDENTIFY_BACKEND` asks for it and the kernel is built,
    else in numpy."""
    kernel = load_kernel() if IDENTIFY_BACKEND == "compiled" else None
    if kernel is None:
        return DelayIdentifier(A, B, dt, max_steps, steps)
    return CompiledIdentifier(kernel, A, B, dt, max_steps, steps)


def _every_period(measured: dict[str, Channel], dt: float) -> bool:
    """Whether the end-effector's velocity is measured at every control period, at once
    (what the delay's identification needs)."""
    velocity = measured.get("velocity")
    return (
        velocity is not None
        and velocity.latency_s == 0.0
        and (velocity.rate_hz == 0.0 or velocity.rate_hz >= 1.0 / dt - 1e-9)
    )


def _velocity_at(t: float, dt: float, samples: tuple[Sample, ...]) -> tuple[float, ...] | None:
    """The end-effector velocity (its sample's 3 values) m/s measured at t (None if no
    sample of it)."""
    for sample in samples:
        if sample.channel == "velocity" and abs(sample.t - t) < 1e-9 + 0.5 * dt:
            return sample.values
    return None
