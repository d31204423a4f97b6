"""Online estimate of the pole length from the sensors' samples, with its uncertainty.

The rod can only push or pull along itself, so the sphere's acceleration plus gravity
points along the pole: horizontally, ``r̈_B = s·g·o / h`` per axis, with o = (x_AB,
y_AB) the sway offset, h = √(l² − |o|²) and s = +1 inverted, −1 hanging (the sphere's
vertical acceleration is neglected beside g). The sphere is at ``p_A + o``, so
integrating twice over a window gives, per axis,

    p_A(τ) + o(τ) = a + b·τ + (1/l)·Φ(τ),    Φ = s·g·∬ o·l/h,

linear in 1/l (l/h = 1/cos θ ≈ 1 is taken at the last estimate), with a window's own
start position and velocity (a, b). A least-squares fit over non-overlapping windows of
about two sway time constants needs no mass, no force and no model, and never
differences a noisy sample: the sensors' noise sits in the left side only, and is
integrated in Φ. Its uncertainty is the regression's (the residuals' variance over the
information Σ Φ̃², Φ̃ being Φ with each window's line removed), so a noisy sensor gives
a wide estimate, never a confident wrong one. A jump of the state (a push) spoils the
window it falls in: :meth:`LengthEstimator.reset` drops it.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from model import PlantParams

#: The fewest sway samples a window is fitted with.
MIN_WINDOW_SAMPLES = 6
#: A window spans this many sway time constants sqrt(l/g) of the prior length.
WINDOW_TIME_CONSTANTS = 2.0
#: Position samples kept to interpolate at the sway samples' times.
POSITIONS_KEPT = 512


class LengthEstimator:
    """Least-squares estimate of l from position and sway samples.

    Args:
        params: the model's plant (sign of the configuration, g, the prior l).
    """

    def __init__(self, params: PlantParams):
        self._sign = params.sign
        self._g = params.g
        self._prior = params.l
        self._window_s = WINDOW_TIME_CONSTANTS * math.sqrt(params.l / params.g)
        self._positions: deque[tuple[float, np.ndarray]] = deque(maxlen=POSITIONS_KEPT)
        self._window: list[tuple[float, np.ndarray]] = []  # (t, o (2,)) not yet fitted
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
        for sample in samples:
            if sample.channel == "position":
                self._positions.append((sample.t, np.asarray(sample.values, dtype=float)))
            elif sample.channel == "sway":
                self._window.append((sample.t, np.asarray(sample.values, dtype=float)))
        window = self._window
        window.sort(key=lambda item: item[0])
        if len(window) < MIN_WINDOW_SAMPLES or window[-1][0] - window[0][0] < self._window_s:
            return
        if not self._positions or self._positions[-1][0] < window[-1][0] - 1e-9:
            return  # the positions of the window's end have not arrived yet
        self._fit(window)
        self._window = []

    def _fit(self, window: list[tuple[float, np.ndarray]]) -> None:
        """Add one window's least-squares sums (both axes)."""
        times = np.array([t for t, _ in window])
        offsets = np.array([o for _, o in window])  # (n, 2)
        positions = self._positions_at(times)
        if positions is None:
            return
        length = self.length or self._prior
        lean = 1.0 / np.sqrt(np.maximum(1.0 - (offsets**2).sum(axis=1) / length**2, 0.25))
        tau = times - times[0]
        phi = self._sign * self._g * _double_integral(tau, offsets * lean[:, None])
        y = positions + offsets
        basis = np.column_stack([np.ones_like(tau), tau])
        projector = np.eye(tau.size) - basis @ np.linalg.pinv(basis)
        y_t, phi_t = projector @ y, projector @ phi
        self._yy += float((y_t * y_t).sum())
        self._yp += float((y_t * phi_t).sum())
        self._pp += float((phi_t * phi_t).sum())
        self._dof += 2 * (tau.size - 2)
        self.windows += 1

    def _positions_at(self, times: np.ndarray) -> np.ndarray | None:
        """The end-effector's horizontal positions (n, 2) at ``times``, interpolated from
        the position samples (None where they do not reach)."""
        t = np.array([t for t, _ in self._positions])
        if t[0] > times[0] + 1e-9:
            return None
        p = np.array([v[:2] for _, v in self._positions])
        return np.column_stack([np.interp(times, t, p[:, i]) for i in range(2)])


def _double_integral(tau: np.ndarray, f: np.ndarray) -> np.ndarray:
    """∫₀^τ ∫₀^σ f by the trapezoid rule on the samples' times: (n,) τ, (n, k) f → (n, k)."""
    h = np.diff(tau)[:, None]
    first = np.vstack([np.zeros((1, f.shape[1])), np.cumsum(0.5 * h * (f[1:] + f[:-1]), axis=0)])
    return np.vstack(
        [np.zeros((1, f.shape[1])), np.cumsum(0.5 * h * (first[1:] + first[:-1]), axis=0)]
    )


__all__ = ["LengthEstimator"]
