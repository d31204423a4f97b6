"""Online estimate of the pole length from the sensors' samples, with its uncertainty.

The rod can only push or pull along itself, so the sphere's acceleration plus gravity
points along the pole: horizontally, ``r̈_B = s·o·(g + z̈_B) / h`` per axis, with
o = (x_AB, y_AB) the sway offset, h = √(l² − |o|²), z_B = z_A + s·h the sphere's height
and s = +1 inverted, −1 hanging. The sphere is at ``p_A + o``, so integrating twice over
a window gives, per axis,

    p_A(τ) + o(τ) = a + b·τ + c·τ² + (1/l)·Φ(τ),    Φ = s·∬ o·(l/h)·(g + z̈_B),

linear in 1/l (l/h = 1/cos θ and z̈_B, the second difference of the sphere's height
over the window's samples, are taken at the last estimate), with a window's own start
position and velocity (a, b) and a steady push's acceleration 2c per axis (wind on the
sphere, or an offset of the sway sensor's zero: both lean the pole without accelerating
it, and the lean would otherwise read as a length). The push is steady, so c is one
unknown per axis for the whole fit, not one per window: a window's own parabola would
take most of what a short window shows (the lean during an acceleration), and a
noisy sensor's short windows would then say nothing.

A window grows from its first sway sample: it is fitted once it spans
:data:`FIRST_FIT_TIME_CONSTANTS` sway time constants √(l/g) of the prior length (and
:data:`MIN_WINDOW_SAMPLES` samples), refitted as it grows (every
:data:`REFIT_SAMPLES` samples), and closed at :data:`WINDOW_TIME_CONSTANTS`; then the
next one starts. So the estimate comes early in the first move (a model corrected late
costs more than it saves) and grows as precise as a long window's. The least-squares
fit needs no mass, no force and no model, and never differences a noisy sample in the
regression: the sensors' noise sits in the left side, and is integrated in Φ. Its
uncertainty is the regression's (the residuals' variance times the inverse of the
normal matrix), so a noisy sensor gives a wide estimate, never a confident wrong one. A
jump of the state (a push) spoils the window it falls in: :meth:`LengthEstimator.reset`
drops it; a gap in the sway samples closes it. A window that starts with the rig at rest
(a controller's first step assumes so) is fitted as such, its sphere still and its push
the first sample's lean, unless its own residuals refute that.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np

from model import PlantParams

#: The fewest sway samples a window is fitted with: the sphere's vertical acceleration is
#: the second difference of its height over the window's samples, and over 8 (the crane's
#: half constant at 50 Hz) a 3D move's lift read as a length 3.5 % short, with a 0.6 %
#: standard deviation (applied: 1.20× where 1.05× without adaptation).
MIN_WINDOW_SAMPLES = 16
#: A window is first fitted once it spans this many sway time constants sqrt(l/g) of the
#: prior length (and MIN_WINDOW_SAMPLES samples) ...
FIRST_FIT_TIME_CONSTANTS = 0.5
#: ... refitted each time it has gained this many sway samples ...
REFIT_SAMPLES = 8
#: ... and closed (its sums kept for good) once it spans this many.
WINDOW_TIME_CONSTANTS = 4.0
#: A gap between two sway samples longer than this many times the window's usual
#: spacing closes the window before it (skipped states, dropouts: the integral over a
#: longer gap would be coarse; one lost sample is not).
GAP = 2.5
#: A start at rest is refuted when fitting it so raises the window's residual sum by
#: more than this many of its residual variances (the four rest terms fixed: χ²₄ is
#: above 18.5 one time in a thousand).
REST_REFUTED = 18.5
#: A window is fitted only if its sway moves: the standard deviation of its offsets above
#: this many of the sway sensor's noise σ and of its quantum q, both at least SWAY_FLOOR
#: (a quantised angle at rest dithers by a step or two, an error that does not average
#: out). Below, the offsets are
#: mostly the sensor's own error, which sits in Φ as well as in the left side and pulls
#: the estimate off (errors in the variables): the pivot encoder's pole held still read
#: 0.78 ± 0.11 m for 0.5 m, and a node idling before its first move applied 0.5053 m.
EXCITATION = 3.0
#: The least noise a sway sensor is taken to have in the excitation above, m of offset
#: (the filter's floor): an exact sensor's pole held still says nothing either.
SWAY_FLOOR = 1e-4
#: The least residual standard deviation the estimate's uncertainty is read from, m. An
#: exact sensor's first fit, 55 ms into a move, had residuals of 1e-8 m and read
#: 0.5113 ± 0.0003 m for 0.5 m (a realtime node applied 0.5206 m so): what is off then
#: is the fit's own approximation, which its residuals do not show. (1e-4 m kept the
#: inverted pole's 0.3 m moves waiting for the estimate: 1.22-1.37x.)
RESIDUAL_FLOOR = 1e-5
#: A window whose offset reaches beyond this share of the length (30°, past both
#: configurations' sway limits) is not fitted: a pole swinging to 50° fitted itself to a
#: confident 0.572 ± 0.003 m for 0.35 m from exact samples (l/h and z̈_B taken at a length
#: far off have more than one length that holds).
MAX_SWAY = 0.5
#: Refits of a window's terms at its own estimate before it is given up (from a length
#: 30 % off, two or three).
REFITS = 6
#: Position samples kept to interpolate at the sway samples' times.
POSITIONS_KEPT = 512


class LengthEstimator:
    """Least-squares estimate of l from position and sway samples.

    Args:
        params: the model's plant (sign of the configuration, g, the prior l).
        sway_std, sway_quantum: the sway sensor's noise and quantum, rad (datasheet):
            a window whose sway moves less than :data:`EXCITATION` times either is not
            fitted.
        deferred: a window due for a fit waits for :meth:`fit_pending` (a fit is a
            few milliseconds of numpy: a realtime loop calls it off its control thread;
            the windows are handed over in a thread-safe queue); else :meth:`update`
            fits it at once.
    """

    def __init__(
        self,
        params: PlantParams,
        sway_std: float = 0.0,
        sway_quantum: float = 0.0,
        deferred: bool = False,
    ):
        self._deferred = deferred
        noise = max(sway_std * params.l, sway_quantum * params.l, SWAY_FLOOR)  # m
        self._least_sway = EXCITATION * noise
        # (window, its positions, whether it is closed, whether it started at rest) to
        # fit, oldest first
        self._ready: deque[tuple[list | None, tuple | None, bool, bool]] = deque()
        self._sign = params.sign
        self._g = params.g
        self._prior = params.l
        self._last_length = params.l  # the terms' length when the fit has none, m
        time_constant = math.sqrt(params.l / params.g)
        self._first_fit_s = FIRST_FIT_TIME_CONSTANTS * time_constant
        self._window_s = WINDOW_TIME_CONSTANTS * time_constant
        self._positions: deque[tuple[float, tuple]] = deque(maxlen=POSITIONS_KEPT)
        self._window: list[tuple[float, tuple]] = []  # (t, o (2,)) of the open window
        self._fitted_samples = 0  # the open window's samples at its last fit
        self._rest_next = False  # the next window starts with the rig at rest
        self._window_at_rest = False  # the open window started with the rig at rest
        self._moments = [0.0, 0.0, 0.0, 0.0]  # the open window's Σo_x, Σo_y, Σo_x², Σo_y²
        # the fit's normal equations over the closed windows and both axes, in the
        # unknowns θ = (1/l, c_x, c_y): Σ r rᵀ (3, 3), Σ r ỹ (3,), Σ ỹ², degrees of
        # freedom; and the open window's own, replaced at each of its fits
        self._closed = _Sums()
        self._open = _Sums()
        self._solved: tuple = (None, None, None)  # (closed, open, their solution)
        self.windows = 0  # windows closed

    @property
    def information(self) -> float:
        """Σ Φ̃², m²: how much the fit has seen."""
        return float(self._closed.normal[0, 0] + self._open.normal[0, 0])

    def _solution(self) -> tuple[np.ndarray, np.ndarray] | None:
        """θ = (1/l, c_x, c_y) and its covariance (3, 3) (None before any information),
        solved once per change of the sums (a loop reads the length and its deviation
        every step)."""
        closed, open_ = self._closed, self._open
        solved = self._solved
        if solved[0] is closed and solved[1] is open_:
            return solved[2]
        self._solved = (closed, open_, _solve(closed.plus(open_)))
        return self._solved[2]

    @property
    def length(self) -> float | None:
        """The estimated length, m (None before any information)."""
        solution = self._solution()
        if solution is None or solution[0][0] <= 0.0:
            return None
        return float(1.0 / solution[0][0])

    @property
    def std(self) -> float | None:
        """The estimate's standard deviation, m (None without an estimate)."""
        solution = self._solution()
        if solution is None or solution[0][0] <= 0.0:
            return None
        theta, covariance = solution
        return float(math.sqrt(covariance[0, 0]) / theta[0] ** 2)

    def reset(self, at_rest: bool = False) -> None:
        """Forget the window being gathered (after a jump); keep the fit.

        Args:
            at_rest: the rig is at rest (the trolley and the pole still) as the next
                window starts, as a controller's first step assumes: that window's
                sphere starts still and its first sway sample is the steady push's
                lean, which the fit takes where the data do not refute it.
        """
        self._window = []
        self._fitted_samples = 0
        self._moments = [0.0, 0.0, 0.0, 0.0]
        self._open = _Sums()
        self._rest_next = at_rest
        self._window_at_rest = False

    def update(self, samples) -> None:
        """Take one period's samples (any channels; position and sway are used)."""
        for sample in samples:
            if sample.channel == "position":
                self._positions.append((sample.t, sample.values))
            elif sample.channel == "sway":
                if not self._positions or sample.t < self._positions[0][0] - 1e-9:
                    continue  # before the first position: the window could not be fitted
                self._add_sway(sample.t, sample.values)
        window = self._window
        if len(window) < MIN_WINDOW_SAMPLES:
            return
        span = window[-1][0] - window[0][0]
        closed = span >= self._window_s
        if span < self._first_fit_s or (
            not closed and len(window) - self._fitted_samples < REFIT_SAMPLES
        ):
            return
        if self._positions[-1][0] < window[-1][0] - 1e-9:
            return  # the positions of the window's end have not arrived yet
        self._hand_over(closed)
        if not self._deferred:
            self.fit_pending()

    def fit_pending(self) -> None:
        """Fit the windows handed over since the last call (of an open window, only its
        latest)."""
        while self._ready:
            window, recent, closed, at_rest = self._ready.popleft()
            if window is None:  # moved too little, or not fittable: it says nothing
                self._open = _Sums()
            elif closed or not self._ready:
                self._fit(window, recent, closed, at_rest)

    def _add_sway(self, t: float, offset: tuple) -> None:
        """One sway sample into the open window (in time order); a gap closes the window
        before it, and the sample starts the next."""
        window = self._window
        if window and t < window[-1][0]:  # a late sample among the window's
            window.append((t, offset))
            window.sort(key=lambda item: item[0])
            self._add_moments(offset)
            return
        if len(window) >= 3:
            spacing = (window[-1][0] - window[0][0]) / (len(window) - 1)  # the usual
            if t - window[-1][0] > GAP * spacing:
                span = window[-1][0] - window[0][0]
                if len(window) >= MIN_WINDOW_SAMPLES and span >= self._first_fit_s:
                    self._hand_over(closed=True)
                else:
                    self.reset()
                window = self._window
        if not window:
            self._window_at_rest, self._rest_next = self._rest_next, False
        window.append((t, offset))
        self._add_moments(offset)

    def _add_moments(self, offset: tuple) -> None:
        m = self._moments
        m[0] += offset[0]
        m[1] += offset[1]
        m[2] += offset[0] * offset[0]
        m[3] += offset[1] * offset[1]

    def _moves(self) -> bool:
        """Whether the open window's sway moves enough to say something: the standard
        deviation of its offsets above :data:`EXCITATION` times the sensor's noise."""
        n = len(self._window)
        sx, sy, sxx, syy = self._moments
        variance = (sxx - sx * sx / n) / n + (syy - sy * sy / n) / n
        return variance > self._least_sway**2

    def _hand_over(self, closed: bool) -> None:
        """Queue the open window for a fit (a copy of it while it stays open)."""
        window, at_rest = self._window, self._window_at_rest
        if not self._moves():  # the sensor's own error, mostly: nothing to fit
            if closed:  # a rig at rest that did not move is at rest still
                self.reset(at_rest=at_rest)
            else:
                self._fitted_samples = len(window)
            self._ready.append((None, None, closed, at_rest))
            return
        if self._positions[0][0] > window[0][0] + 1e-9:
            recent = None  # the positions kept do not reach back to the window's start
        else:
            recent = tuple(self._positions)  # sliced to the window's by the fit
        if closed:
            self._window = []
            self._fitted_samples = 0
            self._moments = [0.0, 0.0, 0.0, 0.0]
            self._window_at_rest = False
        else:
            self._fitted_samples = len(window)
            window = list(window)
        if recent is not None:
            self._ready.append((window, recent, closed, at_rest))
        else:  # it cannot be fitted: it says nothing
            self._ready.append((None, None, closed, at_rest))

    def _fit(self, window: list, recent: tuple, closed: bool, at_rest: bool) -> None:
        """One window's least-squares sums (both axes), from its sway samples and the
        position samples that span it, kept for good if it is ``closed``, else as the
        open window's. A window ``at_rest`` at its start is fitted as such (its sphere
        still, its push the first sample's lean) unless its residuals refute that
        (:data:`REST_REFUTED`)."""
        times = np.array([t for t, _ in window])
        offsets = np.array([o for _, o in window])  # (n, 2)
        reach = MAX_SWAY * (self.length or self._last_length)
        sums = None  # past MAX_SWAY (a pole near falling) the window says nothing
        if (offsets * offsets).sum(axis=1).max() <= reach * reach:
            recent = _since(recent, times[0])
            t = np.array([t for t, _ in recent])
            p = np.array([v for _, v in recent])
            positions = np.column_stack([np.interp(times, t, p[:, i]) for i in range(3)])
            tau = times - times[0]
            sums = self._window_sums(tau, offsets, positions, at_rest=False)
            if at_rest:
                rested = self._window_sums(tau, offsets, positions, at_rest=True)
                if rested is not None and (sums is None or not _refutes(sums, rested)):
                    sums = rested
        # the open window's sums are this window's (or its earlier part's): replaced
        self._open = sums if sums is not None and not closed else _Sums()
        if sums is None:  # too far a swing, or terms that never matched its length
            return
        if closed:
            self._closed = self._closed.plus(sums)
            self.windows += 1

    def _window_sums(self, tau, offsets, positions, at_rest: bool) -> _Sums | None:
        """A window's sums; the terms taken at the estimate (l/h, z̈_B) are refitted with
        the window's own estimate until it holds, from the last estimate the fit gave
        (the prior before any: a window after one a push dropped starts from where the
        fit was); None if it does not hold within :data:`REFITS` (its terms would belong
        to another length than its estimate). At rest the sphere's start velocity is
        none (only its start position is a nuisance) and a row per axis says its start
        acceleration is none: 2c + Φ̈(0)/l = 0, Φ̈(0) = s·o₀·g, weighed as the data
        (its noise, that of o₀ times g/l, over the samples' own)."""
        columns = [np.ones_like(tau)] if at_rest else [np.ones_like(tau), tau]
        q, _ = np.linalg.qr(np.column_stack(columns))

        def detrended(f):  # off the window's own start (and speed)
            return f - q @ (q.T @ f)

        y_t = detrended(positions[:, :2] + offsets)  # (n, 2)
        push_t = detrended(tau * tau)  # the regressor of a steady push's c, (n,)
        length = self.length or self._last_length
        for _ in range(REFITS):  # until the length the terms are taken at holds
            phi_t = detrended(self._phi(tau, offsets, positions[:, 2], length))
            sums = _Sums.of_window(phi_t, push_t, y_t, len(columns))
            if at_rest:
                for axis in range(2):
                    row = np.zeros(3)
                    row[0] = length * self._sign * offsets[0, axis]
                    row[1 + axis] = 2.0 * length / self._g
                    sums = sums.plus(_Sums(np.outer(row, row), np.zeros(3), 0.0, 1))
            try:
                total = self._closed.plus(sums)
                theta = np.linalg.solve(total.normal, total.rhs)
            except np.linalg.LinAlgError:
                return sums  # a window alone cannot part a lean from a push yet
            if theta[0] <= 0.0:  # no length yet (noise): the terms stay at the last one
                return sums
            if abs(1.0 / theta[0] / length - 1.0) < 1e-3:
                self._last_length = 1.0 / theta[0]
                return sums
            length = 1.0 / theta[0]
        return None

    def _phi(self, tau, offsets, z_A, length: float) -> np.ndarray:
        """Φ (n, 2) over a window at the pole length ``length``, m."""
        h = length * np.sqrt(np.maximum(1.0 - (offsets**2).sum(axis=1) / length**2, 0.25))
        height = z_A + self._sign * h  # z_B, m
        vertical = self._g + np.gradient(np.gradient(height, tau), tau)  # g + z̈_B, m/s²
        return self._sign * _double_integral(tau, offsets * (length / h * vertical)[:, None])


class _Sums:
    """A fit's normal equations in θ = (1/l, c_x, c_y): ``normal`` Σ r rᵀ (3, 3),
    ``rhs`` Σ r ỹ (3,), ``yy`` Σ ỹ² (m²) and its degrees of freedom ``dof``."""

    def __init__(self, normal=None, rhs=None, yy: float = 0.0, dof: int = 0):
        self.normal = np.zeros((3, 3)) if normal is None else normal
        self.rhs = np.zeros(3) if rhs is None else rhs
        self.yy = yy
        self.dof = dof

    @classmethod
    def of_window(cls, phi_t, push_t, y_t, nuisances: int) -> _Sums:
        """One window's: the x axis' regressors are (Φ̃_x, τ̃², 0), the y axis'
        (Φ̃_y, 0, τ̃²); Φ̃ (n, 2), τ̃² (n,), ỹ (n, 2), detrended off ``nuisances``
        terms per axis."""
        sums = cls(yy=float((y_t * y_t).sum()), dof=2 * (push_t.size - nuisances))
        for axis in range(2):
            rows = np.zeros((push_t.size, 3))
            rows[:, 0] = phi_t[:, axis]
            rows[:, 1 + axis] = push_t
            sums.normal += rows.T @ rows
            sums.rhs += rows.T @ y_t[:, axis]
        return sums

    def plus(self, other: _Sums) -> _Sums:
        """Both fits' sums together."""
        return _Sums(
            self.normal + other.normal,
            self.rhs + other.rhs,
            self.yy + other.yy,
            self.dof + other.dof,
        )


def _solve(sums: _Sums) -> tuple[np.ndarray, np.ndarray] | None:
    """θ = (1/l, c_x, c_y) of ``sums`` and its covariance (3, 3), the residual variance
    at least RESIDUAL_FLOOR² (None before any information)."""
    if sums.normal[0, 0] <= 0.0 or sums.dof <= 3:
        return None
    try:
        inverse = np.linalg.inv(sums.normal)
    except np.linalg.LinAlgError:
        return None
    theta = inverse @ sums.rhs
    rss = max(sums.yy - float(theta @ sums.rhs), 0.0)
    return theta, inverse * max(rss / (sums.dof - 3), RESIDUAL_FLOOR**2)


def _refutes(free: _Sums, rested: _Sums) -> bool:
    """Whether a window's own residuals refute its start at rest: the rest fit's
    residual sum exceeds the free fit's by more than :data:`REST_REFUTED` of the free
    fit's residual variance (each fitted alone: a least-squares fit of its sums)."""
    rss_free, dof_free = _residuals(free)
    rss_rest, _ = _residuals(rested)
    if dof_free <= 0:
        return True
    return rss_rest - rss_free > REST_REFUTED * max(rss_free, 1e-30) / dof_free


def _residuals(sums: _Sums) -> tuple[float, int]:
    """The residual sum of squares of the least-squares fit of ``sums`` alone, and its
    degrees of freedom (its normal matrix may be singular: a window alone cannot part
    a lean from a push)."""
    theta = np.linalg.lstsq(sums.normal, sums.rhs, rcond=None)[0]
    rank = np.linalg.matrix_rank(sums.normal)
    return max(sums.yy - float(theta @ sums.rhs), 0.0), sums.dof - int(rank)


def _since(positions: tuple, start: float) -> list[tuple[float, tuple]]:
    """The position samples (t, p (3,)) from the last one at or before ``start`` on,
    oldest first (``positions`` reach back to it)."""
    times = [t for t, _ in positions]
    first = max(bisect.bisect_right(times, start + 1e-9) - 1, 0)
    return list(positions[first:])


def _double_integral(tau: np.ndarray, f: np.ndarray) -> np.ndarray:
    """∫₀^τ ∫₀^σ f by the trapezoid rule on the samples' times: (n,) τ, (n, k) f → (n, k)."""
    h = np.diff(tau)[:, None]
    first = np.vstack([np.zeros((1, f.shape[1])), np.cumsum(0.5 * h * (f[1:] + f[:-1]), axis=0)])
    return np.vstack(
        [np.zeros((1, f.shape[1])), np.cumsum(0.5 * h * (first[1:] + first[:-1]), axis=0)]
    )


__all__ = ["LengthEstimator"]
