"""Online estimate of the pole length from the sensors' samples, with its uncertainty.

The rod can only push or pull along itself, so the sphere's acceleration plus gravity
points along the pole: horizontally, ``r̈_B = s·o·(g + z̈_B) / h`` per axis, with
o = (x_AB, y_AB) the sway offset, h = √(l² − |o|²), z_B = z_A + s·h the sphere's height
and s = +1 inverted, −1 hanging. The sphere is at ``p_A + o``, so integrating twice over
a window gives, per axis,

    p_A(τ) + o(τ) = a + b·τ + c·τ² + (1/l)·Φ(τ),    Φ = s·∬ o·(l/h)·(g + z̈_B),

linear in 1/l (l/h = 1/cos θ and z̈_B, the second difference of the sphere's height
over the window's samples, are taken at the last estimate), with a window's own start
position and velocity (a, b) and a steady push's acceleration 2c (wind on the sphere,
or an offset of the sway sensor's zero: both lean the pole without accelerating it, and
the lean would otherwise read as a length). A least-squares fit over non-overlapping
windows (of half a sway time constant √(l/g) with a fine sway sensor, four with a
noisy one: :data:`WINDOW_TIME_CONSTANTS`) needs no mass, no
force and no model, and never differences a noisy sample in the regression: the
sensors' noise sits in the left side, and is integrated in Φ. Its uncertainty is the
regression's (the residuals' variance over the information Σ Φ̃², Φ̃ being Φ with each
window's parabola removed), so a noisy sensor gives a wide estimate, never a confident
wrong one. A jump of the state (a push) spoils the window it falls in:
:meth:`LengthEstimator.reset` drops it.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from model import PlantParams

#: The fewest sway samples a window is fitted with: the sphere's vertical acceleration is
#: the second difference of its height over the window's samples, and over 8 (the crane's
#: half constant at 50 Hz) a 3D move's lift read as a length 3.5 % short, with a 0.6 %
#: standard deviation (applied: 1.20× where 1.05× without adaptation).
MIN_WINDOW_SAMPLES = 16
#: A window spans this many sway time constants sqrt(l/g) of the prior length (at least
#: MIN_WINDOW_SAMPLES samples): short with a fine sway sensor, so that the estimate comes
#: early in the first move (a model corrected late costs more than it saves); long with a
#: noisy one, whose short windows say nothing. (Two constants for the pivot encoder's
#: steps gave 0.645 ± 0.009 m for 0.65 m in the library's loop, and the bench's pivot
#: rows gained, but in a realtime run that skipped states it applied 0.561 m to a 0.5 m
#: pole: not taken until that is understood.)
WINDOW_TIME_CONSTANTS = {"fine": 0.5, "noisy": 4.0}
#: A sway sensor is fine when its noise, quantisation included (q/√12), is below this, rad
#: (the pivot encoder's 0.05° steps are: 0.014°; the crane camera's 0.1° is not).
FINE_SWAY_STD = math.radians(0.03)
#: A window with a gap between two sway samples longer than this many times their
#: usual spacing is not fitted.
GAP = 1.5
#: Position samples kept to interpolate at the sway samples' times.
POSITIONS_KEPT = 512


class LengthEstimator:
    """Least-squares estimate of l from position and sway samples.

    Args:
        params: the model's plant (sign of the configuration, g, the prior l).
        sway_std: the sway sensor's noise, its quantisation included, rad (datasheet).
        deferred: a complete window waits for :meth:`fit_pending` (a fit is a few
            milliseconds of numpy: a realtime loop calls it off its control thread; the
            windows are handed over in a thread-safe queue); else :meth:`update` fits
            it at once.
    """

    def __init__(self, params: PlantParams, sway_std: float = 0.0, deferred: bool = False):
        self._deferred = deferred
        self._ready: deque[tuple[list, list]] = deque()  # (window, its positions) to fit
        self._sign = params.sign
        self._g = params.g
        self._prior = params.l
        windows = WINDOW_TIME_CONSTANTS["fine" if sway_std <= FINE_SWAY_STD else "noisy"]
        self._window_s = windows * math.sqrt(params.l / params.g)
        self._positions: deque[tuple[float, tuple]] = deque(maxlen=POSITIONS_KEPT)
        self._window: list[tuple[float, tuple]] = []  # (t, o (2,)) not yet fitted
        # the fit's sums over fitted windows and axes: Σỹ², ΣỹΦ̃, ΣΦ̃², degrees of freedom
        self._yy = self._yp = self._pp = 0.0
        self._dof = 0
        self.windows = 0  # windows fitted

    @property
    def information(self) -> float:
        """Σ Φ̃², m²: how much the fit has seen."""
        return self._pp

    @property
    def length(self) -> float | None:
        """The estimated length, m (None before any information)."""
        if self._pp <= 0.0 or self._yp <= 0.0:
            return None
        return self._pp / self._yp

    @property
    def std(self) -> float | None:
        """The estimate's standard deviation, m (None without an estimate)."""
        length = self.length
        if length is None or self._dof <= 1:
            return None
        inverse = 1.0 / length
        rss = self._yy - inverse * self._yp
        inverse_std = math.sqrt(max(rss, 0.0) / (self._dof - 1) / self._pp)
        return inverse_std * length * length

    def reset(self) -> None:
        """Forget the window being gathered (after a jump or a gap); keep the fit."""
        self._window.clear()

    def update(self, samples) -> None:
        """Take one period's samples (any channels; position and sway are used)."""
        window = self._window
        for sample in samples:
            if sample.channel == "position":
                self._positions.append((sample.t, sample.values))
            elif sample.channel == "sway":
                if not self._positions or sample.t < self._positions[0][0] - 1e-9:
                    continue  # before the first position: the window could not be fitted
                if window and sample.t < window[-1][0]:
                    window.append((sample.t, sample.values))
                    window.sort(key=lambda item: item[0])
                else:
                    window.append((sample.t, sample.values))
        if len(window) < MIN_WINDOW_SAMPLES or window[-1][0] - window[0][0] < self._window_s:
            return
        if not self._positions or self._positions[-1][0] < window[-1][0] - 1e-9:
            return  # the positions of the window's end have not arrived yet
        recent = self._positions_since(window[0][0])
        self._window = []
        if recent is not None:
            self._ready.append((window, recent))
        if not self._deferred:
            self.fit_pending()

    def fit_pending(self) -> None:
        """Fit the complete windows not fitted yet."""
        while self._ready:
            self._fit(*self._ready.popleft())

    def _fit(self, window: list[tuple[float, tuple]], recent: list[tuple[float, tuple]]) -> None:
        """Add one window's least-squares sums (both axes), from its sway samples and the
        position samples that span it; the terms taken at the estimate (l/h, z̈_B) are
        refitted with the window's own estimate until it holds."""
        times = np.array([t for t, _ in window])
        steps = np.diff(times)
        if steps.max() > GAP * np.median(steps):
            return  # samples lost (skipped states, dropouts): the integral would be coarse
        offsets = np.array([o for _, o in window])  # (n, 2)
        t = np.array([t for t, _ in recent])
        p = np.array([v for _, v in recent])
        positions = np.column_stack([np.interp(times, t, p[:, i]) for i in range(3)])
        tau = times - times[0]
        q, _ = np.linalg.qr(np.column_stack([np.ones_like(tau), tau, tau * tau]))
        projector = np.eye(tau.size) - q @ q.T  # off the window's parabolas
        y_t = projector @ (positions[:, :2] + offsets)
        length = self.length or self._prior
        for _ in range(3):  # until the length the terms are taken at holds (once, mostly)
            phi_t = projector @ self._phi(tau, offsets, positions[:, 2], length)
            yp, pp = float((y_t * phi_t).sum()), float((phi_t * phi_t).sum())
            if yp <= 0.0 or pp <= 0.0:
                break
            refit = (self._pp + pp) / (self._yp + yp)
            if abs(refit / length - 1.0) < 1e-3:
                break
            length = refit
        self._yy += float((y_t * y_t).sum())
        self._yp += float((y_t * phi_t).sum())
        self._pp += float((phi_t * phi_t).sum())
        self._dof += 2 * (tau.size - 3)
        self.windows += 1

    def _phi(self, tau, offsets, z_A, length: float) -> np.ndarray:
        """Φ (n, 2) over a window at the pole length ``length``, m."""
        h = length * np.sqrt(np.maximum(1.0 - (offsets**2).sum(axis=1) / length**2, 0.25))
        height = z_A + self._sign * h  # z_B, m
        vertical = self._g + np.gradient(np.gradient(height, tau), tau)  # g + z̈_B, m/s²
        return self._sign * _double_integral(tau, offsets * (length / h * vertical)[:, None])

    def _positions_since(self, start: float) -> list[tuple[float, tuple]] | None:
        """The position samples (t, p (3,)) from the last one at or before ``start`` on,
        oldest first (None where they do not reach back to it)."""
        recent = []
        for t, p in reversed(self._positions):  # the window's own, newest first
            recent.append((t, p))
            if t <= start + 1e-9:
                break
        else:
            return None
        recent.reverse()
        return recent


def _double_integral(tau: np.ndarray, f: np.ndarray) -> np.ndarray:
    """∫₀^τ ∫₀^σ f by the trapezoid rule on the samples' times: (n,) τ, (n, k) f → (n, k)."""
    h = np.diff(tau)[:, None]
    first = np.vstack([np.zeros((1, f.shape[1])), np.cumsum(0.5 * h * (f[1:] + f[:-1]), axis=0)])
    return np.vstack(
        [np.zeros((1, f.shape[1])), np.cumsum(0.5 * h * (first[1:] + first[:-1]), axis=0)]
    )


__all__ = ["LengthEstimator"]
