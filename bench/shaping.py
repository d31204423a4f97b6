"""Input shaping and a stiff end-effector servo: the open-loop baselines of bench/quality.py.

A shaper is a sequence of impulses (amplitudes A_i summing to 1 at times t_i); the
shaped reference is the plain Ruckig move convolved with it, r_s(t) = Σ A_i r(t − t_i),
for position, velocity and acceleration alike. It cancels the sway a motion-driven
trolley excites at the frequency it is designed for:

* ZV (Smith's posicast, 1957): 1/2, 1/2 at 0, T/2 — zero vibration at ω, sensitive to
  an error in it;
* ZVD (Singer and Seering, 1990): 1/4, 1/2, 1/4 at 0, T/2, T — zero vibration and zero
  slope at ω, flatter around it;
* EI (extra-insensitive, V = 5 %): (1+V)/4, (1−V)/2, (1+V)/4 at 0, T/2, T — allows V of
  the unshaped vibration at ω itself, zero at two frequencies either side, so the band
  where it stays below V is the widest of the three;

with T = 2π/ω the sway period (the pendulum is undamped). Under a stiff position servo
the trolley moves as commanded, so the frequency to shape for is √(g/l), not the
force-driven cart's √(g(m_e+m_s)/(m_e l)).

:class:`ServoPD` is that servo: force = (m_e+m_s)·a_ref + Kp (p_ref − p) + Kd (v_ref − v)
plus the weight, with Kp = (m_e+m_s) ω_n², Kd = 2 ζ (m_e+m_s) ω_n, ω_n = ``SERVO_RATIO``·√(g/l)
and ζ = 1, clipped to the controller's force limits. It ignores the sway.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from antisway.config import Config
from controller import ControllerSettings, Reference, build_reference
from model import NX, POS, VEL, PlantParams
from model.sensors import CHANNELS

#: The servo's natural frequency over the pendulum's √(g/l): stiff enough that the
#: load's reaction (m_s·g·θ) moves the end-effector by well under a millimetre.
SERVO_RATIO = 5.0
SERVO_DAMPING = 1.0
#: EI's allowed vibration at the design frequency, as a fraction of the unshaped one.
EI_V = 0.05


@dataclasses.dataclass(frozen=True)
class Shaper:
    """Impulses: ``amplitudes`` (k,) summing to 1 at ``times`` (k,) s, the first at 0."""

    name: str
    amplitudes: tuple[float, ...]
    times: tuple[float, ...]

    @property
    def duration(self) -> float:
        """How much longer than the plain move the shaped one lasts, s."""
        return self.times[-1]

    def vibration(self, omega) -> np.ndarray:
        """Residual vibration of an undamped oscillator of frequency ``omega`` (rad/s, any
        shape) after the shaped input, as a fraction of the unshaped input's:
        |Σ A_i exp(j ω t_i)|."""
        w = np.asarray(omega, dtype=float)[..., None]
        return np.abs(np.sum(np.asarray(self.amplitudes) * np.exp(1j * w * self.times), axis=-1))


def zv(omega: float) -> Shaper:
    """Zero-vibration shaper for an undamped mode at ``omega`` rad/s."""
    half = math.pi / omega
    return Shaper("ZV", (0.5, 0.5), (0.0, half))


def zvd(omega: float) -> Shaper:
    """Zero-vibration-and-derivative shaper for an undamped mode at ``omega`` rad/s."""
    half = math.pi / omega
    return Shaper("ZVD", (0.25, 0.5, 0.25), (0.0, half, 2 * half))


def ei(omega: float, v: float = EI_V) -> Shaper:
    """Extra-insensitive shaper (vibration ``v`` at ``omega`` rad/s, zero either side)."""
    half = math.pi / omega
    return Shaper("EI", ((1 + v) / 4, (1 - v) / 2, (1 + v) / 4), (0.0, half, 2 * half))


def servo_sway_frequency(plant: PlantParams) -> float:
    """√(g/l), rad/s: the sway frequency of a pendulum on a motion-driven pivot."""
    return math.sqrt(plant.g / plant.l)


def plain_settings(settings: ControllerSettings) -> ControllerSettings:
    """``settings`` with the payload plan off: the plain end-effector reference."""
    return dataclasses.replace(settings, plan=dataclasses.replace(settings.plan, payload=False))


def plain_reference(cfg: Config, start=(0.0, 0.0, 0.0)) -> Reference:
    """The plain Ruckig end-effector reference with the configured limits and the
    controller's acceleration cap (no payload shaping), at rest at ``start`` (3,) m."""
    return build_reference(cfg.plant, plain_settings(cfg.controller), start)


def reference_duration(cfg: Config, target, start=(0.0, 0.0, 0.0)) -> float:
    """The plain reference's duration from rest at ``start`` to ``target`` (3,) m, s."""
    return plain_reference(cfg, start).set_target(0.0, target)


class ShapedReference:
    """A plain reference convolved with a shaper (None: the plain one): ``at`` and
    ``end_time`` as ``controller.Reference``'s. It starts a move only at rest."""

    def __init__(self, reference: Reference, shaper: Shaper | None):
        self.plain = reference
        self.shaper = shaper
        self._impulses = (
            [(1.0, 0.0)]
            if shaper is None
            else list(zip(shaper.amplitudes, shaper.times, strict=True))
        )

    def end_time(self) -> float:
        """When the shaped move reaches its target at rest, s."""
        moved = self.plain.duration() > 0
        return self.plain.end_time() + (self._impulses[-1][1] if moved else 0.0)

    def set_target(self, t: float, position, limits=None) -> float:
        """Start a move to ``position`` (3,) m at t s; returns the shaped move's duration."""
        if t < self.end_time() - 1e-9:
            raise ValueError("a shaped reference starts a move only at rest")
        return self.plain.set_target(t, position, limits) + self._impulses[-1][1]

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) (3,) each at time t s."""
        p, v, a = np.zeros(3), np.zeros(3), np.zeros(3)
        for amplitude, delay in self._impulses:
            pi, vi, ai = self.plain.at(t - delay)
            p += amplitude * pi
            v += amplitude * vi
            a += amplitude * ai
        return p, v, a


class NewestSamples:
    """What a baseline law sees: the newest sample of each channel as it comes, no
    filter (zeros before a channel's first sample)."""

    def __init__(self) -> None:
        self._x = np.zeros(NX)

    def state(self, y) -> np.ndarray:
        """The state (10,) the samples y show (a state (10,) is taken as it is)."""
        if isinstance(y, np.ndarray) and y.shape == (NX,):
            return y
        for sample in y:
            self._x[CHANNELS[sample.channel]] = sample.values
        return self._x


class TargetLaw:
    """Base of the baseline laws: targets set before the first step start at its time.
    A law is stepped with the sensors' samples (or a whole state (10,)), read through
    :class:`NewestSamples` (``_seen``)."""

    def __init__(self, reference):
        self.reference = reference
        self._pending: tuple | None = None
        self._started = False
        self._t = 0.0
        self._seen = NewestSamples().state

    def set_target(self, position, limits=None, t: float | None = None):
        if not self._started:
            self._pending = (position, limits)
            return None
        return self.reference.set_target(self._t if t is None else t, position, limits)

    def _start(self, t: float) -> None:
        self._t = t
        if not self._started:
            self._started = True
            if self._pending is not None:
                self.reference.set_target(t, *self._pending)
                self._pending = None


class ServoPD(TargetLaw):
    """A stiff PD on the end-effector following a (shaped) plain reference (module
    docstring); the sway is not fed back.

    Args:
        cfg: the model's plant and the controller's settings (limits, reference).
        shaper: the reference's shaper, None for the plain reference.
    """

    def __init__(self, cfg: Config, shaper: Shaper | None = None):
        super().__init__(ShapedReference(plain_reference(cfg), shaper))
        plant = cfg.plant
        self.mass = plant.total_mass
        self.omega_n = SERVO_RATIO * servo_sway_frequency(plant)
        self.kp = self.mass * self.omega_n**2
        self.kd = 2 * SERVO_DAMPING * self.mass * self.omega_n
        self._weight = np.array([0.0, 0.0, self.mass * plant.g])
        self._force_min = np.asarray(cfg.controller.limits.force_min)
        self._force_max = np.asarray(cfg.controller.limits.force_max)

    def step(self, t: float, y) -> np.ndarray:
        """The force (3,) N at t s for the samples y: the end-effector's encoders only."""
        self._start(t)
        x = self._seen(y)
        p, v, a = self.reference.at(t)
        u = self.mass * a + self.kp * (p - x[POS]) + self.kd * (v - x[VEL]) + self._weight
        return np.clip(u, self._force_min, self._force_max)
