"""Online estimate of the pole length from the sway itself.

The rod can only push or pull along itself, so the sphere's acceleration plus
gravity, ``w = r̈_B + g ẑ``, points along the pole: ``(x_AB, y_AB) = s·l·w_h / |w|``
(model/flatness.py). Whenever the sphere accelerates sideways, each control period
gives a measurement of l that needs no mass, no force and no model: a least-squares
fit of ``y = s·(x_AB, y_AB)·|w|`` on ``φ = w_h``, ``l̂ = Σφ·y / Σφ·φ``.

``r̈_B`` is the difference of the sphere's velocity over a window of about 20 ms
(at least one period), and the offset is averaged over the same window, so the
fit is second-order accurate in the window and little moved by sensor noise.
Samples with little sideways acceleration carry no information and noise only;
they are skipped, as are jumps (a push changes the velocity in one step and shows
an acceleration far beyond anything a controlled move makes).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from model import SWAY, PlantParams
from model.geometry import payload_point_values

#: Sideways payload accelerations below this carry no length information, m/s².
MIN_ACCEL = 0.1
#: Accelerations beyond this many g are jumps (pushes), not motion, dimensionless.
MAX_ACCEL_G = 2.0
#: The fit's information Σ|w_h|²·dt, (m/s²)²·s, before it offers an estimate.
MIN_INFORMATION = 0.005
#: The window over which the sphere's velocity is differenced, s.
WINDOW_S = 0.02
#: The estimate is offered once it moved by less than this fraction over the last
#: window: early in a move the fit changes by percents from one period to the next,
#: and every change of the model costs a correction of the plan.
SETTLED = 0.003


class LengthEstimator:
    """Least-squares estimate of l from consecutive measured states.

    Args:
        params: the model's plant (sign of the configuration, g, the prior l).
        dt: the period between updates, s.
    """

    def __init__(self, params: PlantParams, dt: float):
        self._prior = params.l
        self._sign = params.sign
        self._g = params.g
        self._dt = dt
        self._m = max(1, round(WINDOW_S / dt))
        self._inv_window = 1.0 / (self._m * dt)
        # (sphere velocity x, y, z, x_AB, y_AB) of the last window's periods, and the
        # offsets' running sums over them
        self._history: deque[tuple[float, ...]] = deque(maxlen=self._m + 1)
        self._sum_x = self._sum_y = 0.0
        self._phi_y = 0.0
        self._phi_phi = 0.0
        self._recent: deque[float] = deque(maxlen=self._m + 1)

    @property
    def information(self) -> float:
        """Σ|w_h|²·dt so far, (m/s²)²·s: how much the fit has seen."""
        return self._phi_phi * self._dt

    @property
    def length(self) -> float | None:
        """The estimated length, m (None until the fit has enough information and has
        settled: moved by less than SETTLED over the last window)."""
        if self.information < MIN_INFORMATION or self._phi_y <= 0.0:
            return None
        if len(self._recent) <= self._m or max(self._recent) > (1.0 + SETTLED) * min(self._recent):
            return None
        return self._phi_y / self._phi_phi

    def reset(self) -> None:
        """Forget the window (after a gap in the states); keep what was learnt."""
        self._history.clear()
        self._sum_x = self._sum_y = 0.0

    def update(self, x: np.ndarray) -> None:
        """Take the measured state x (10,) of the next period."""
        # The sphere's vertical velocity needs z_AB, hence l: the best fit so far.
        length = self._recent[-1] if self._recent else self._prior
        _, _, _, v_x, v_y, v_z = payload_point_values(x, length, self._sign)
        offset_x, offset_y = float(x[SWAY.start]), float(x[SWAY.start + 1])
        history = self._history
        if len(history) == history.maxlen:
            _, _, _, gone_x, gone_y = history[0]
            self._sum_x -= gone_x
            self._sum_y -= gone_y
        history.append((v_x, v_y, v_z, offset_x, offset_y))
        self._sum_x += offset_x
        self._sum_y += offset_y
        if len(history) <= self._m:
            return
        first = history[0]
        w_x = (v_x - first[0]) * self._inv_window
        w_y = (v_y - first[1]) * self._inv_window
        w_z = (v_z - first[2]) * self._inv_window + self._g
        size = math.hypot(w_x, w_y)
        if size < MIN_ACCEL or size > MAX_ACCEL_G * self._g:
            return
        # the offset over the window, by the trapezoid rule (the velocity difference is
        # the acceleration's integral over the same window)
        o_x = self._sum_x - 0.5 * (first[3] + offset_x)
        o_y = self._sum_y - 0.5 * (first[4] + offset_y)
        scale = self._sign * math.sqrt(w_x * w_x + w_y * w_y + w_z * w_z) / self._m
        self._phi_y += (w_x * o_x + w_y * o_y) * scale
        self._phi_phi += size * size
        if self._phi_y > 0.0:
            self._recent.append(self._phi_y / self._phi_phi)
