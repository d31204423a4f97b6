"""Online estimate of the pole length from the sensors' samples, with its uncertainty.

An output-error fit: the sway offsets o = (x_AB, y_AB) the sensor measured are compared
with those of the pendulum driven by the end-effector's recorded path, simulated at a
grid of lengths at once. With the end-effector's position p_A(t) given, the offset obeys,
per axis,

    ö = k·o − p̈_A + f,

with k the stiffness ∂ẍ_AB/∂x_AB of the plant's acceleration-input form
(model/acceleration_input.py, the Lagrangian's) linearised at rest, s·(g + z̈_A)/l for a
sphere on a massless pole (s = +1 inverted: it grows; −1 hanging: it swings), taken at
the sphere's vertical acceleration and scaled by l/h (the sway's second order, read off
the measured offsets: :meth:`_Pendulum.simulate`), and f a steady push on the sphere
(wind), m/s². Between two position samples the path is taken straight, so p̈_A is an
impulse at each sample and the offset follows the pendulum's own motion in between: the
simulation is exact for that path, and never differences a noisy sway sample in the
regression. A window's record is fitted by least squares in its nuisances, which enter
linearly and are profiled out at each length: the push per axis and, unless the window
starts with the rig at rest (then the pole rests in the push's lean), the offset and
the sphere's velocity at its start. What is left, the residual sum of squares as a
function of ln l, is scanned on a coarse grid over [0.45, 2.2]× the prior length, then
on a fine one about its least, and a parabola through the fine one gives the estimate
(its vertex) and its uncertainty (its curvature: the information on ln l, the residual
sum scaled by the residual variance, itself at least the sensor's datasheet noise, and
widened for the residuals' correlation from sample to sample). So a
noisy sensor gives a wide estimate, never a confident wrong one, and the fit comes near
the Cramér–Rao bound of the samples (a pendulum's phase says more than its lean).

A window grows from its first sway sample: it is fitted once it spans
:data:`FIRST_FIT_TIME_CONSTANTS` sway time constants √(l/g) of the prior length (and
:data:`MIN_WINDOW_SAMPLES` samples), refitted as it grows (each
:data:`REFIT_GROWTH` of its span: often early, when the estimate is needed, seldom
later; once the estimate is :data:`PRECISE`, only when closed), and closed at
:data:`WINDOW_TIME_CONSTANTS` (dropped unfitted once the closed windows are precise); a
closed window is kept as its own estimate and information (a parabola in ln l), to which
the next windows' fits add theirs. So the estimate comes early in the first move, and grows
as precise as many windows'. A jump of the state the sway showed (a push) is a kick of
the sphere's velocity of unknown size between two sway samples, two more nuisances per
axis (:meth:`LengthEstimator.push`); :meth:`LengthEstimator.reset` drops the window (a
restart); a gap in the position samples closes it. A
window that starts with the rig at rest (a controller's first step assumes so) is
fitted as such, unless its own residuals refute that. Lost or late sway samples cost
only their share: the simulation runs on the positions' times.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass
from functools import cache
from operator import itemgetter

import casadi as ca
import numpy as np

from controller import length_fit_kernel
from model import NU, NX, PlantParams
from model.acceleration_input import acceleration_input

#: Where a fit's arithmetic runs (the record's terms, the simulations, the residual sums,
#: their correlation, the parabola): ``"compiled"``, in C (controller/length_fit.c,
#: :mod:`controller.length_fit_kernel`; a fit ~0.3 ms for ~1.7 ms) where a C compiler is
#: found, else numpy; or ``"numpy"``, the reference (the same arithmetic, the same results
#: to rounding). Read as an estimator is made.
FIT_BACKEND = "compiled"

#: The fewest sway samples a window is fitted with.
MIN_WINDOW_SAMPLES = 6
#: A window is first fitted once it spans this many sway time constants sqrt(l/g) of the
#: prior length (and MIN_WINDOW_SAMPLES samples) ...
FIRST_FIT_TIME_CONSTANTS = 0.5
#: ... refitted each time its span has grown by this share since its last fit (at 25 Hz
#: and a crane's √(l/g) of 0.32 s: at spans of 0.16, 0.20, 0.24, 0.32, 0.40, 0.48,
#: 0.60 s, ..., a dozen fits in a window) ...
REFIT_GROWTH = 0.2
#: ... and closed (kept as its estimate and information) once it spans this many.
WINDOW_TIME_CONSTANTS = 4.0
#: Once the estimate's relative standard deviation is below this, a growing window is
#: fitted only when it closes, and once the closed windows' is, windows are dropped
#: unfitted (the pole's length is fixed: they would add nothing the controller uses, and
#: a library loop's step fits inline: with every window fitted as it grew, 5 % of a
#: moving loop's steps took ~10 ms, the step's p99).
PRECISE = 0.003
#: A gap between two position samples longer than this many times the usual spacing
#: closes the window before it (skipped states: the path across it is not straight).
GAP = 2.5
#: The coarse grid's lengths: this many, log-spaced over [LOWEST, HIGHEST]× the prior
#: (the model's length is held within [1/2, 2]× it).
COARSE = 41
LOWEST, HIGHEST = 0.45, 2.2
#: The fine grid's: this many, about the coarse grid's least or the last estimate
#: (:meth:`LengthEstimator._profile`).
FINE = 9
#: The most lag-one autocorrelation of the residuals the information is widened for.
MOST_CORRELATION = 0.9
#: The most pushes a window takes as nuisances before it is dropped.
MOST_PUSHES = 4
#: The most fine grids a fit lays (:meth:`LengthEstimator._profile`).
REFINES = 4
#: A start at rest is refuted when fitting it so raises the window's residual sum by
#: more than this many of its residual variances (the four rest terms fixed: χ²₄ is
#: above 18.5 one time in a thousand of white noise; the pivot encoder's steps are not,
#: and a balanced pole dithers a step about rest: at 18.5 its rest was refuted in the
#: first move's 0.2 s, and the estimate, at 0.40 ± 13 % for 0.65 m, came 0.08 s later and
#: the move settled at 2.1× instead of 1.14×. The camera's rope released swinging 0.05 m
#: raised it by 90 at its first fit, 0.2 s in, and by thousands from 0.4 s).
REST_REFUTED = 60.0
#: A window is fitted only if its sway moves: the standard deviation of its offsets above
#: this many of the sway sensor's noise σ and of its quantum q, both at least SWAY_FLOOR
#: (a quantised angle at rest dithers by a step or two, an error that does not average
#: out: the pivot encoder's pole held still read 0.78 ± 0.11 m for 0.5 m, and a node
#: idling before its first move applied 0.5053 m).
EXCITATION = 3.0
#: The least noise a sway sensor is taken to have in the excitation above, m of offset
#: (the filter's floor): an exact sensor's pole held still says nothing either.
SWAY_FLOOR = 1e-4
#: The least residual standard deviation the estimate's uncertainty is read from, m: an
#: exact sensor's residuals are the linear model's own error (the sway's second order,
#: the straight path between samples), which they show only in part.
RESIDUAL_FLOOR = 1e-5
#: The least relative standard deviation the estimate reports: the fit's own accuracy
#: (exact samples of swings of 5–11°, and of a pole leaning 14° in a wind and swinging to
#: 27°, read lengths 0.006–0.01 % off, up to three of the deviations their residuals
#: alone gave).
LEAST_STD = 2e-4
#: A window whose offset reaches beyond this share of the length (30°, past both
#: configurations' sway limits) is not fitted: the linear pendulum does not hold there.
MAX_SWAY = 0.5
#: The rates of the sway's square and of the end-effector's height (the stiffness's
#: second order) are read off quadratics over this many sway time constants (the pivot
#: encoder's steps, differenced, made the sphere's vertical acceleration 10 % of g per
#: sample); the sway's own second order, at twice the pendulum's rate, loses under 2 %.
SMOOTHING_TIME_CONSTANTS = 0.2
#: Position samples kept to span the open window.
POSITIONS_KEPT = 1024


class LengthEstimator:
    """Output-error estimate of l from position and sway samples.

    Args:
        params: the model's plant (its configuration, masses, g, and the prior l the
            grid of lengths is laid about).
        sway_std, sway_quantum: the sway sensor's noise and quantum, rad (datasheet): a
            window whose sway moves less than :data:`EXCITATION` times either is not
            fitted, and the residual variance is taken as at least their share.
        deferred: a window due for a fit waits for :meth:`fit_pending` (a fit is
            0.3-0.5 ms in C, 1.7 ms in numpy: a realtime loop calls it off its control thread;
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
        self._least_sway = EXCITATION * max(
            sway_std * params.l, sway_quantum * params.l, SWAY_FLOOR
        )
        # the residual variance's floor, m²: the sensor's noise and rounding as offsets
        self._least_variance = max(
            (sway_std * params.l) ** 2 + (sway_quantum * params.l) ** 2 / 12.0, RESIDUAL_FLOOR**2
        )
        self._pendulum = _Pendulum(params)
        self._prior = params.l
        self._coarse = math.log(params.l) + np.linspace(
            math.log(LOWEST), math.log(HIGHEST), COARSE
        )  # ln l, (COARSE,)
        time_constant = math.sqrt(params.l / params.g)
        self._first_fit_s = FIRST_FIT_TIME_CONSTANTS * time_constant
        self._window_s = WINDOW_TIME_CONSTANTS * time_constant
        # (the window's samples, the positions and the pushes; whether it is closed;
        # whether it started at rest) to fit, oldest first; samples None: it says nothing
        self._ready: deque[tuple[tuple | None, bool, bool]] = deque()
        self._positions: deque[tuple[float, tuple]] = deque(maxlen=POSITIONS_KEPT)
        self._window: list[tuple[float, tuple]] = []  # (t, o (2,)) of the open window
        self._pushes: list[float] = []  # the times of the pushes within it, s
        self._fitted_span = 0.0  # the open window's span at its last fit, s
        self._rest_next = False  # the next window starts with the rig at rest
        self._rest_since: float | None = None  # ... still from then on, s (None: not yet known)
        self._window_at_rest = False  # the open window started with the rig at rest
        self._window_start: float | None = None  # ... still from then on, s
        self._moments = [0.0, 0.0, 0.0, 0.0]  # the open window's Σo_x, Σo_y, Σo_x², Σo_y²
        # the closed windows' information on ln l and its sum times their estimates
        self._closed = (0.0, 0.0)
        # the fit with the open window: (ln l, information), or None; and its own
        self._open: tuple[float, float] | None = None
        self._open_own: tuple[float, float] | None = None
        # (the open and the closed fit it was worked out from, (length, std) or None)
        self._summary: tuple = (None, None, None)
        self.windows = 0  # windows closed and kept

    @property
    def information(self) -> float:
        """The information the fit has on ln l, 1/var(ln l) (0 before any): how much the
        samples have said."""
        if self._open is not None:
            return self._open[1]
        return self._closed[0]

    def _estimate(self) -> tuple[float, float] | None:
        """(ln l, its information), or None before any."""
        return _joined(self._open, self._closed)

    @property
    def length(self) -> float | None:
        """The estimated length, m (None before any information)."""
        summary = self.length_and_std()
        return None if summary is None else summary[0]

    @property
    def std(self) -> float | None:
        """The estimate's standard deviation, m (None without an estimate): from the
        information, and at least :data:`LEAST_STD` of the length."""
        summary = self.length_and_std()
        return None if summary is None else summary[1]

    def length_and_std(self) -> tuple[float, float] | None:
        """(:attr:`length`, :attr:`std`), m, or None before any information: worked out
        once per fit (a fit replaces its tuples, the open window's or the closed ones')."""
        fit, closed = self._open, self._closed  # read once: what the summary is of
        summary = self._summary
        if summary[0] is not fit or summary[1] is not closed:
            estimate = _joined(fit, closed)
            value = None
            if estimate is not None:
                length = math.exp(estimate[0])
                value = (length, length * max(1.0 / math.sqrt(estimate[1]), LEAST_STD))
            summary = self._summary = (fit, closed, value)
        return summary[2]

    def reset(self, at_rest: bool = False, since: float | None = None) -> None:
        """Forget the window being gathered (after a jump); keep the closed windows.

        Args:
            at_rest: the rig is at rest (the end-effector and the pole still) as the next
                window starts, as a controller's first step assumes: that window's sphere
                starts still at its offset, which the fit takes where the data do not
                refute it.
            since: the time the rig is still from, s (None: the next position sample's,
                a first step's). The window's pendulum starts still then, not at its
                first sway sample: a camera's first frame comes up to a frame after the
                move began (the inverted pole's 0.5 m move, its first frame 40 ms in,
                read 0.472 ± 0.06 % for 0.5 m from a pendulum started still there).
        """
        self._window = []
        self._pushes = []
        self._fitted_span = 0.0
        self._moments = [0.0, 0.0, 0.0, 0.0]
        self._open = self._open_own = None
        self._rest_next = at_rest
        self._rest_since = since if at_rest else None
        self._window_at_rest = False
        self._window_start = None

    def push(self, t: float) -> None:
        """A jump of the state that the sway sample measured at ``t`` s showed (a push
        on the pole, as the state estimate saw it), so it came after the window's sway
        sample before: the open window takes the sphere's velocity changes at both
        samples' times as nuisances (a kick between them, to first order in its time),
        up to :data:`MOST_PUSHES` pushes; beyond, the window is dropped
        (:meth:`reset`). Before any window, the next one does not start at rest."""
        if not self._window:
            self._rest_next = False
        elif len(self._pushes) >= 2 * MOST_PUSHES:
            self.reset()
        else:
            before = [s for s, _ in self._window if s < t - 1e-9]
            self._pushes.extend([before[-1] if before else t, t])

    def update(self, samples) -> None:
        """Take one period's samples (any channels; position and sway are used)."""
        for sample in samples:
            if sample.channel == "position":
                self._add_position(sample.t, sample.values)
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
            not closed and span < (1.0 + REFIT_GROWTH) * self._fitted_span - 1e-9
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
            record, closed, at_rest = self._ready.popleft()
            if record is None:  # moved too little, or not fittable: it says nothing
                self._open = self._open_own = None
            elif (closed or not self._ready) and not self._precise(closed):
                self._fit(_Record.of(*record), closed, at_rest)

    def _precise(self, closed: bool) -> bool:
        """Whether a window's fit would add nothing the controller uses (:data:`PRECISE`):
        a closed one's, once the closed windows' estimate is precise (it is dropped); a
        growing one's, once the estimate is (it is fitted when it closes)."""
        information = self._closed[0] if closed else self.information
        return information * PRECISE**2 > 1.0

    def _add_position(self, t: float, values: tuple) -> None:
        """One position sample; a gap since the last closes the open window."""
        positions = self._positions
        if len(positions) >= 2 and self._window:
            usual = positions[-1][0] - positions[-2][0]
            if t - positions[-1][0] > GAP * usual:
                window = self._window
                if (
                    len(window) >= MIN_WINDOW_SAMPLES
                    and window[-1][0] - window[0][0] >= self._first_fit_s
                ):
                    self._hand_over(closed=True)
                else:
                    self.reset()
        if self._rest_next and self._rest_since is None:
            self._rest_since = t
        positions.append((t, values))

    def _add_sway(self, t: float, offset: tuple) -> None:
        """One sway sample into the open window (kept in time order)."""
        window = self._window
        if not window:
            self._window_at_rest, self._rest_next = self._rest_next, False
            self._window_start = self._rest_since if self._window_at_rest else None
        window.append((t, offset))
        if len(window) > 1 and t < window[-2][0]:  # a late sample among the window's
            window.sort(key=lambda item: item[0])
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
        """Queue the open window's record for a fit (or, if it moved too little or its
        positions are gone, a note that it says nothing); a closed one starts the next."""
        window, at_rest = self._window, self._window_at_rest
        record = None  # copied as they are: the arrays are the fit's to build, off the loop
        if self._moves() and self._positions[0][0] <= window[0][0] + 1e-9:
            record = (list(window), tuple(self._positions), list(self._pushes), self._window_start)
        if closed:
            still = record is None and not self._moves()
            standing = self._open, self._open_own  # until the window's fit replaces them
            # a rig at rest that did not move still is, from the window's last sample on
            self.reset(at_rest=at_rest and still, since=window[-1][0])
            if record is not None:
                self._open, self._open_own = standing
        else:
            self._fitted_span = window[-1][0] - window[0][0]
        self._ready.append((record, closed, at_rest))

    def _fit(self, record: _Record, closed: bool, at_rest: bool) -> None:
        """Fit one window's record: its own estimate and information, kept for good if it
        is ``closed`` (added to the closed windows'), else joined with theirs as the open
        window's."""
        guess = self._open_own or self._estimate()  # where the window's least likely is
        self._open = self._open_own = None
        reach = MAX_SWAY * (self.length or self._prior)
        if np.max(np.sum(record.offsets**2, axis=1)) > reach * reach:
            return  # past MAX_SWAY (a pole near falling) the window says nothing
        own = self._profile(record, at_rest, guess)
        if own is None:
            return
        information, weighted = self._closed
        if closed:
            self._closed = (information + own[1], weighted + own[1] * own[0])
            self.windows += 1
        else:
            self._open_own = own
            total = information + own[1]
            self._open = ((weighted + own[1] * own[0]) / total, total)

    def _profile(
        self, record: _Record, at_rest: bool, guess: tuple[float, float] | None
    ) -> tuple[float, float] | None:
        """The window's own estimate (ln l, information), None where its cost has no
        least inside the grid.

        The first grid is a fine one about the ``guess``, ± four of its deviations, if
        that is sharper than the coarse grid's step (a window's refits, the windows
        after the first); else, or if no parabola comes of it, the coarse grid, then a
        fine one about its least, ± a coarse step. A parabola through a fine grid gives
        the estimate; the grid is laid again ± four of its deviations about it until
        that is within a factor of four of the grid's (the cost is a parabola near its
        least only; at most :data:`REFINES` grids), and moved on where the least is at
        its edge. The information is the parabola's curvature over the residuals'
        correlation (:meth:`_correlation`). A window ``at_rest`` is fitted so unless its
        residuals refute it (:data:`REST_REFUTED`, decided on the first grid)."""
        step = self._coarse[1] - self._coarse[0]
        decided: list[bool] = []  # whether the window is fitted at rest, once decided

        pendulum = self._pendulum
        if pendulum.kernel is not None:  # (its own terms: _Record.terms' in C)
            kicks = 2 * pendulum.kernel_record(record).n_p
        else:
            kicks = 2 * record.terms(pendulum.smoothing_s).kicks.size
        n = 2 * record.offsets.shape[0]  # the offsets fitted, both axes'

        def cost(grid):  # χ²: the window's residual sum over its residual variance
            if decided:
                (rss,) = self._residuals(record, grid, (decided[0],))
            elif at_rest and n > 7 + kicks:  # both starts' sums, to decide
                rest, free = self._residuals(record, grid, (True, False))
                variance = max(free.min() / (n - 7 - kicks), self._least_variance)
                decided.append(bool(rest.min() - free.min() <= REST_REFUTED * variance))
                rss = rest if decided[0] else free
            else:
                decided.append(at_rest)
                (rss,) = self._residuals(record, grid, (decided[0],))
            dof = n - 3 - kicks if decided[0] else n - 7 - kicks
            return rss / max(rss.min() / max(dof, 1), self._least_variance)

        low, high = self._coarse[0], self._coarse[-1]

        def refined(fine):  # the parabola through a fine grid suited to its curvature
            fit = None
            for _ in range(REFINES):
                values = cost(fine)
                fit = _parabola(fine, values, self._pendulum.kernel)
                span = 0.5 * (fine[-1] - fine[0])
                if fit is None:
                    j = int(np.argmin(values))
                    if not 0 < j < FINE - 1 and low <= fine[j] <= high:
                        fine = fine + (fine[j] - fine[FINE // 2])  # on to where the least is
                        continue
                    return None
                if not low <= fit[0] <= high:
                    return None  # beyond the grid: no length holds there
                width = min(4.0 / math.sqrt(fit[1]), 0.5 * (high - low))  # four deviations
                if 0.25 * span <= width <= 4.0 * span:
                    break
                fine = fit[0] + np.linspace(-width, width, FINE)
            if fit is None:
                return None
            return fit[0], fit[1] / self._correlation(record, fit[0], decided[0])

        if guess is not None and guess[1] * step * step > 1.0:
            fit = refined(guess[0] + np.linspace(-4.0, 4.0, FINE) / math.sqrt(guess[1]))
            if fit is not None:
                return fit
        values = cost(self._coarse)
        j = int(np.argmin(values))
        if j == 0 or j == COARSE - 1:
            return None  # beyond the grid: no length holds there
        centre = _vertex(self._coarse[j - 1 : j + 2], values[j - 1 : j + 2])
        return refined(centre + np.linspace(-step, step, FINE))

    def _correlation(self, record: _Record, x: float, at_rest: bool) -> float:
        """How much the residuals' correlation from sample to sample widens the estimate,
        (1 + ρ)/(1 − ρ) ≥ 1 with ρ their lag-one autocorrelation at ln l = x (pooled over
        both axes, at most :data:`MOST_CORRELATION`): a quantised sway, or the model's
        own error, is not white, and n correlated samples say what fewer independent
        ones would. The residuals' sums in C where the pendulum has the kernel (the
        nuisances by their normal equations), else in numpy (by ``lstsq``)."""
        pendulum = self._pendulum
        sums = None
        if pendulum.kernel is not None:
            sums = pendulum.kernel.correlation(
                pendulum.kernel_record(record), math.exp(x), *pendulum.constants, at_rest
            )
        if sums is None:
            sums = self._correlation_sums_numpy(record, x, at_rest)
        power, lagged = sums
        if power <= 0.0:
            return 1.0
        rho = min(lagged / power, MOST_CORRELATION)
        return max((1.0 + rho) / (1.0 - rho), 1.0)

    def _correlation_sums_numpy(
        self, record: _Record, x: float, at_rest: bool
    ) -> tuple[float, float]:
        """:meth:`_correlation`'s sums in numpy: of the squared residuals at ln l = x and
        of their lag-one products (both axes), m²."""
        forced, bases = self._pendulum.simulate(np.array([math.exp(x)]), record)
        y = record.offsets - forced[:, 0, :]  # (n_s, 2)
        columns = _nuisances(bases[:, 0], at_rest)  # (n_s, c)
        residual = y - columns @ np.linalg.lstsq(columns, y, rcond=None)[0]
        power = float(np.sum(residual * residual))
        if power <= 0.0:
            return power, 0.0
        return power, float(np.sum(residual[1:] * residual[:-1]))

    def _residuals(
        self, record: _Record, grid: np.ndarray, starts: tuple[bool, ...]
    ) -> list[np.ndarray]:
        """The residual sums of squares (n_l,) m² of the window's offsets against the
        pendulum at each ln l of ``grid`` (n_l,), its nuisances profiled out, one per
        start of ``starts``: True, at rest (a steady push per axis, the pole at rest in
        the lean it holds); False, free (the push, the start's offset and the sphere's
        velocity per axis). In C where the pendulum has the kernel (:data:`FIT_BACKEND`),
        else :meth:`_residuals_numpy`."""
        pendulum = self._pendulum
        if pendulum.kernel is not None:
            rss = pendulum.kernel.residuals(
                pendulum.kernel_record(record), np.exp(grid), *pendulum.constants, starts
            )
            if rss is not None:
                return list(rss)
        return self._residuals_numpy(record, grid, starts)

    def _residuals_numpy(
        self, record: _Record, grid: np.ndarray, starts: tuple[bool, ...]
    ) -> list[np.ndarray]:
        """:meth:`_residuals` in numpy: the reference, and the fallback without a C
        compiler."""
        forced, bases = self._pendulum.simulate(np.exp(grid), record)  # (n_s, n_l, 2 | 4)
        y = record.offsets[:, None, :] - forced  # (n_s, n_l, 2): what the nuisances explain
        total = np.einsum("sla,sla->l", y, y)
        return [
            np.maximum(total - _explained(_nuisances(bases, at_rest), y), 0.0) for at_rest in starts
        ]


def _joined(
    fit: tuple[float, float] | None, closed: tuple[float, float]
) -> tuple[float, float] | None:
    """(ln l, its information) of the fit with the open window, else of the closed
    windows' (their information on ln l and its sum times their estimates); None before
    any."""
    if fit is not None:
        return fit
    information, weighted = closed
    return None if information <= 0.0 else (weighted / information, information)


def _explained(columns: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The sum of squares (n_l,) of y (n_s, n_l, 2) that least squares in the columns
    (n_s, n_l, c) explains, per length (the same columns for both axes)."""
    gram = np.einsum("slb,slc->lbc", columns, columns)  # (n_l, c, c)
    gram += 1e-12 * np.trace(gram, axis1=1, axis2=2)[:, None, None] * np.eye(columns.shape[2])
    cross = np.einsum("slb,sla->lba", columns, y)  # (n_l, c, 2)
    return np.einsum("lba,lba->l", cross, np.linalg.solve(gram, cross))


def _nuisances(bases: np.ndarray, at_rest: bool) -> np.ndarray:
    """The columns (..., c) of the bases (..., 4 + n_p) (:meth:`_Pendulum.simulate`) the
    nuisances of a start at rest (the push from its lean, the kicks) or a free one (the
    start's offset and rate, the push, the kicks) take."""
    start = bases[..., 3:4] if at_rest else bases[..., :3]
    return np.concatenate([start, bases[..., 4:]], axis=-1)


class _Record:
    """A window's samples: sway offsets ``offsets`` (n_s, 2) m at ``times`` (n_s,) s, the
    end-effector's positions ``positions`` (n_k, 3) m at ``knots`` (n_k,) s spanning them
    (the first at or before the first sway sample, the last at or after the last), and
    the times (n_p,) s of the sphere's velocity changes the pushes seen within it take
    (two per push)."""

    def __init__(self, times, offsets, knots, positions, pushes=()):
        self.times, self.offsets, self.knots, self.positions = times, offsets, knots, positions
        self.pushes = np.asarray(pushes, dtype=float)
        self._terms: _Terms | None = None
        self.kernel_record: length_fit_kernel.Record | None = None  # (_Pendulum's, once)

    def __getstate__(self) -> dict:  # copied or pickled: without the kernel's pointers
        return {**self.__dict__, "kernel_record": None}

    def terms(self, smoothing_s: float) -> _Terms:
        """The record's :class:`_Terms` (once), its rates read off quadratics over
        ``smoothing_s`` s (:func:`_rates`)."""
        if self._terms is not None:
            return self._terms
        knots, path = self.knots, self.positions
        h = np.diff(knots)  # (n_int,)
        if h.size == 0:
            raise ValueError("a record needs two position samples")
        # the straight path's chords lie h²·p̈/8 off the path between the knots (h²·p̈/12
        # on average): driven by knots moved by as much the other way, the pendulum
        # sees the path's mean, and its offsets at the knots are off by the move
        bend = np.zeros((knots.size, 2))
        bend[1:-1] = np.diff(path[:, :2], 2, axis=0) / 12.0
        velocity = np.diff(path[:, :2] - bend, axis=0) / h[:, None]  # (n_int, 2)
        jumps = np.zeros((knots.size, 3))
        jumps[0, :2] = -velocity[0]
        jumps[1:-1, :2] = -np.diff(velocity, axis=0)
        jumps[:-1, 2] += 0.5 * h  # a steady unit push (1 m/s²), its share of each interval
        jumps[1:, 2] += 0.5 * h
        # the sway's square |o|² at the knots, its rates and the end-effector's vertical
        # acceleration, through the sensors' noise and quantisation
        step = float(np.sum(h)) / h.size  # the mean spacing
        r2 = np.interp(knots, self.times, np.sum(self.offsets**2, axis=1))
        r2_dot, r2_ddot = _rates(r2, step, smoothing_s / step)
        _, lift = _rates(path[:, 2], step, smoothing_s / step)  # z̈_A

        def mid(f):  # over each interval
            return 0.5 * (f[1:] + f[:-1])

        interval = np.searchsorted(knots, self.times, side="right") - 1
        at = np.minimum(np.maximum(interval, 0), h.size - 1)  # (np.clip: slower)
        weight = ((self.times - knots[at]) / h[at])[:, None, None]
        kicks = np.zeros(0, dtype=int)
        if self.pushes.size:  # (np.unique takes as long on none)
            kicks = np.searchsorted(knots, self.pushes - 1e-9)
            kicks = np.unique(np.minimum(kicks, knots.size - 1))
        self._terms = _Terms(
            h, jumps, bend, mid(r2), mid(r2_dot), mid(r2_ddot), mid(lift), kicks, at, weight
        )
        return self._terms

    @classmethod
    def of(
        cls, window: list, positions: tuple, pushes: list[float], start: float | None = None
    ) -> _Record:
        """The record of a window's sway samples (t, o (2,)), the position samples
        (t, p (3,)) kept (reaching back to its first, or to ``start`` s: a window at rest,
        still from then on) and its pushes' times."""
        times = np.array([t for t, _ in window])
        offsets = np.array([o for _, o in window], dtype=float)
        begin = times[0] if start is None else min(start, times[0])
        time = itemgetter(0)  # a position sample's
        first = max(bisect.bisect_right(positions, begin + 1e-9, key=time) - 1, 0)
        last = min(bisect.bisect_left(positions, times[-1] - 1e-9, key=time), len(positions) - 1)
        kept = positions[first : last + 1]
        knots = np.array([t for t, _ in kept])
        return cls(times, offsets, knots, np.array([v for _, v in kept], dtype=float), pushes)


class _Pendulum:
    """The linear pendulum driven by a recorded end-effector path, at many lengths at once.

    Its stiffness at rest k(l, z̈_A) = k₀(l) + k₁(l)·z̈_A, 1/s² (affine in z̈_A), is the
    plant's: ∂ẍ_AB/∂x_AB of the acceleration-input form at rest with the end-effector
    accelerating at (0, 0, z̈_A), read at the prior length and taken as 1/l elsewhere
    (the length is a point mass's pendulum's only one; checked against the form at
    half and twice the prior).

    ``backend`` (default :data:`FIT_BACKEND`): ``"compiled"``, the fit's sums in C
    (:attr:`kernel`, None where no C compiler is found), ``"numpy"``, in numpy
    (:meth:`simulate`, the reference).
    """

    def __init__(self, params: PlantParams, backend: str | None = None):
        self._params = params
        backend = FIT_BACKEND if backend is None else backend
        if backend not in ("compiled", "numpy"):
            raise ValueError(f"unknown fit backend {backend!r}: compiled or numpy")
        self.kernel = length_fit_kernel.load() if backend == "compiled" else None
        self.smoothing_s = SMOOTHING_TIME_CONSTANTS * math.sqrt(params.l / params.g)
        lengths = params.l * np.array([1.0, 0.5, 2.0])
        vectors = np.array([[params.m_e, params.m_s, length, params.g] for length in lengths]).T
        k0, k1 = (
            np.asarray(k).ravel() * lengths for k in _stiffness(params.configuration)(vectors)
        )
        if not (np.allclose(k0, k0[0], rtol=1e-9) and np.allclose(k1, k1[0], rtol=1e-9)):
            raise ValueError(f"the {params.configuration} pendulum's stiffness is not as 1/l")
        self._stiffness = float(k0[0]), float(k1[0])  # k₀·l, k₁·l: m/s², 1
        # the kernel's: the stiffness (k₀·l, k₁·l) and the sign
        self.constants = (*self._stiffness, float(params.sign))

    def kernel_record(self, record: _Record) -> length_fit_kernel.Record:
        """The record in the kernel's form (made once)."""
        if record.kernel_record is None:
            record.kernel_record = self.kernel.record(
                record.times,
                record.offsets,
                record.knots,
                record.positions,
                record.pushes,
                self.smoothing_s,
            )
        return record.kernel_record

    def simulate(self, lengths: np.ndarray, record: _Record) -> tuple[np.ndarray, np.ndarray]:
        """The offsets the pendulum at each of ``lengths`` (n_l,) m shows at the record's
        sway times: forced (n_s, n_l, 2) m, by the path from still at the start (offset
        0, the sphere at rest), and per length the bases (n_s, n_l, 4 + n_p) of what the
        nuisances add, per unit: the free motion from an offset of 1 m (rate 0) and from
        a rate of 1 m/s (offset 0); a steady push on the sphere of 1 m/s² from there;
        that push from the lean it holds at rest; and a kick of the sphere's velocity by
        1 m/s at the knot at or after each of the record's push times (one per knot).

        The path is straight between the knots (its velocity u̇_j over interval j), so
        the offset swings freely within each interval and its rate jumps by
        −(u̇_j − u̇_{j−1}) at knot j (and starts at −u̇_0: the sphere still). With the
        bases' matrix Y (det 1), a jump δ_j at knot j moves the offset at knot i ≥ j by
        y₂(t_i)·y₁(t_j)·δ_j − y₁(t_i)·y₂(t_j)·δ_j: the forced offsets are two cumulative
        sums over the bases. The stiffness over an interval is the model's at rest,
        taken at the sphere's vertical acceleration z̈_B = z̈_A + s·ḧ and scaled by l/h
        (the pole leans by o/h, not o/l), h = √(l² − |o|²) read off the measured offsets
        (the sway's second order, which a swing of 10° makes a length 2–3 % off).
        """
        terms = record.terms(self.smoothing_s)
        h = terms.h
        a0, a1 = self._stiffness
        length = lengths[None, :]  # (1, n_l)
        squared = length**2
        pole = np.sqrt(np.maximum(squared - terms.r2[:, None], 0.25 * squared))  # h
        twice = 2.0 * pole
        h_dot = -terms.r2_dot[:, None] / twice
        h_ddot = -terms.r2_ddot[:, None] / twice - h_dot**2 / pole
        sphere_lift = terms.lift[:, None] + self._params.sign * h_ddot  # z̈_B (n_int, n_l)
        k = (a0 + a1 * sphere_lift) / pole  # (n_int, n_l): (k₀ + k₁ z̈_B)·l/h
        sign = self._params.sign  # k's: the pole grows (+1) or swings (−1)
        root = np.sqrt(np.maximum(sign * k, 1e-9))
        phase = root * h[:, None]
        if sign > 0.0:
            c, sine = np.cosh(phase), np.sinh(phase)
        else:
            c, sine = np.cos(phase), np.sin(phase)
        # the intervals' transitions [[c, s], [d, c]] (2, 2, n_k, n_l), after the start's
        # identity at knot 0: written over by their products so far, whose first row is
        # the bases' offsets at the knots
        transitions = np.empty((2, 2, h.size + 1, lengths.size))
        transitions[:, :, 0] = 0.0
        transitions[0, 0, 0] = transitions[1, 1, 0] = 1.0
        transitions[0, 0, 1:] = transitions[1, 1, 1:] = c
        transitions[0, 1, 1:] = sine / root  # s: ∂o(h)/∂ȯ(0)
        transitions[1, 0, 1:] = sign * root * sine  # d: ∂ȯ(h)/∂o(0)
        _prefix_products(transitions[:, :, 1:])
        y = transitions[0]  # y₁, y₂ (2, n_k, n_l)
        y1, y2 = y
        jumps = terms.jumps.T[:, None, :, None]  # (3, 1, n_k, 1)
        sums = np.cumsum(jumps * y[None], axis=2)  # Σ y₁δ, Σ y₂δ (3, 2, n_k, n_l)
        forced = y2 * sums[:, 0] - y1 * sums[:, 1]  # (3, n_k, n_l)
        # at the knots: the forced offsets (2), then the bases (4 + n_p)
        knotted = np.empty((h.size + 1, lengths.size, 6 + terms.kicks.size))
        knotted[:, :, :2] = (forced[:2] - terms.bend.T[:, :, None]).transpose(1, 2, 0)
        knotted[:, :, 2] = y1
        knotted[:, :, 3] = y2
        knotted[:, :, 4] = forced[2]
        # the push's response from its own lean at rest: k·o + f = 0 at the start
        knotted[:, :, 5] = forced[2] - y1 / k[0][None, :]
        for i, j in enumerate(terms.kicks, start=6):  # a kick of the sphere's velocity at knot j
            knotted[:, :, i] = y2 * y1[j] - y1 * y2[j]
            knotted[:j, :, i] = 0.0
        at, w = terms.at, terms.weight  # at the sway samples' times: straight between knots
        sampled = (1.0 - w) * knotted[at] + w * knotted[at + 1]
        return sampled[:, :, :2], sampled[:, :, 2:]


@dataclass(frozen=True)
class _Terms:
    """What a record's simulation takes of it at every length: the knots' spacing ``h``
    (n_int,) s; the offset rate's jumps ``jumps`` (n_k, 3) m/s at the knots (the path's,
    both axes, and a steady unit push's share); the knots' move ``bend`` (n_k, 2) m; per
    interval the sway's square ``r2`` (n_int,) m², its rates ``r2_dot``, ``r2_ddot`` and
    the end-effector's vertical acceleration ``lift`` m/s²; the knots ``kicks`` (n_p,) of
    the pushes; and per sway sample the interval ``at`` (n_s,) and its share ``weight``
    (n_s, 1, 1) of the way along it."""

    h: np.ndarray
    jumps: np.ndarray
    bend: np.ndarray
    r2: np.ndarray
    r2_dot: np.ndarray
    r2_ddot: np.ndarray
    lift: np.ndarray
    kicks: np.ndarray
    at: np.ndarray
    weight: np.ndarray


def _rates(f: np.ndarray, step: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """The first and second rates (n,) each of f (n,) sampled every ``step`` s, from
    least-squares quadratics over centred windows of about ``width`` samples
    (Savitzky–Golay: exact for a quadratic, smoothing the noise; at the ends, the end
    windows' quadratics); zeros for fewer than three samples."""
    n = f.size
    m = min(max(round(0.5 * width), 1), (n - 1) // 2)
    if m < 1:
        return np.zeros(n), np.zeros(n)
    offsets, fit = _quadratic_fit(m)
    windows = np.lib.stride_tricks.as_strided(
        f, (n - 2 * m, 2 * m + 1), (f.strides[0], f.strides[0]), writeable=False
    )  # (n−2m, 2m+1): the samples about each
    coefficients = windows @ fit.T  # (n−2m, 3)
    first, second = np.empty(n), np.empty(n)
    first[m : n - m] = coefficients[:, 1]
    second[m : n - m] = 2.0 * coefficients[:, 2]
    for rows, at in ((slice(0, m), coefficients[0]), (slice(n - m, n), coefficients[-1])):
        x = offsets[:m] if rows.start == 0 else offsets[m + 1 :]
        first[rows] = at[1] + 2.0 * at[2] * x
        second[rows] = 2.0 * at[2]
    return first / step, second / step**2


@cache
def _quadratic_fit(m: int) -> tuple[np.ndarray, np.ndarray]:
    """The offsets −m..m (2m+1,) and the least-squares map (3, 2m+1) from a window's
    samples to its quadratic's coefficients a₀, a₁, a₂ (per sample, per sample²)."""
    offsets = np.arange(-m, m + 1, dtype=float)
    return offsets, np.linalg.pinv(np.vander(offsets, 3, increasing=True))


def _prefix_products(m: np.ndarray) -> None:
    """Write over the 2×2 matrices M_j (m (2, 2, n, k): n in sequence, k sequences) their
    products P_j = M_j ··· M_1 M_0: log₂ n steps of doubling (Hillis–Steele), each over
    all of them at once."""
    n, shift = m.shape[2], 1
    while shift < n:
        later, earlier = m[:, :, shift:], m[:, :, :-shift]
        product = later[:, :1] * earlier[None, 0]  # [i, j]: later[i, 0]·earlier[0, j] ...
        product += later[:, 1:] * earlier[None, 1]  # ... + later[i, 1]·earlier[1, j]
        later[...] = product
        shift *= 2


@cache
def _stiffness(kind: str) -> ca.Function:
    """p (4, 3) -> (k₀, k₁) (1, 3) each: ∂ẍ_AB/∂x_AB of the acceleration-input form of
    ``kind`` at rest with the end-effector accelerating at (0, 0, a_z), k₀ + k₁·a_z, 1/s²
    and 1/m, for three parameter vectors at once."""
    form = acceleration_input(kind)
    x, a_z, p = ca.SX.sym("x", NX), ca.SX.sym("a_z"), ca.SX.sym("p", 4)
    a = ca.vertcat(ca.DM.zeros(NU - 1), a_z)
    xdot = form(x, a, ca.DM.zeros(3), p)[0]
    k = ca.substitute(ca.jacobian(xdot[8], x[6]), x, ca.DM.zeros(NX))
    k0 = ca.substitute(k, a_z, 0.0)
    k1 = ca.substitute(ca.jacobian(k, a_z), a_z, 0.0)
    return ca.Function(f"stiffness_{kind}", [p], [k0, k1], ["p"], ["k0", "k1"]).map(3)


def _vertex(x: np.ndarray, f: np.ndarray) -> float:
    """The vertex of the parabola through three points (x (3,) evenly spaced, f (3,)),
    or the middle one's x if it opens downwards."""
    curvature = f[0] - 2.0 * f[1] + f[2]
    if curvature <= 0.0:
        return float(x[1])
    step = x[1] - x[0]
    return float(x[1] + 0.5 * step * (f[0] - f[2]) / curvature)


def _parabola(
    x: np.ndarray, cost: np.ndarray, kernel: length_fit_kernel.Kernel | None = None
) -> tuple[float, float] | None:
    """(vertex, information) of the least-squares parabola a·(x − x̂)² + b through a χ²
    cost (n,) at ln l (n,): x̂ and a = 1/var(x̂); None if it opens downwards or its
    vertex is beyond the points. The quadratic in C with a ``kernel``, else ``polyfit``."""
    centre = x.mean()
    quadratic = None if kernel is None else kernel.quadratic(x - centre, cost)
    c2, c1 = np.polyfit(x - centre, cost, 2)[:2] if quadratic is None else quadratic
    if c2 <= 0.0:
        return None
    vertex = centre - c1 / (2.0 * c2)
    if not x[0] <= vertex <= x[-1]:
        return None
    return float(vertex), float(c2)


__all__ = ["LengthEstimator"]
