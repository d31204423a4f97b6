"""The state estimate from real sensors: a Kalman filter with late, multi-rate samples,
and constant disturbances for offset-free control.

The linear model is augmented with five constant disturbances (Pannocchia &
Rawlings' offset-free MPC): force offsets ``d_u`` (3, N) on the end-effector's
axes, entering like the input, and a horizontal force ``d_s`` (2, N) on the
sphere. At the equilibrium the two act on different states (``d_u`` on the
end-effector's acceleration, ``d_s`` only on the sphere's relative one), so both are
observable from the position and the sway. ``DisturbanceEstimator.steady`` maps them
to the steady state ``(Δx, Δu)`` they imply at the same end-effector position — the
lean a steady push calls for and the force that cancels it — so the MPC works in
deviation coordinates about it and has no steady-state error.

The sensors (model/sensors.py) give samples of some channels, each at its own rate,
some late, some lost. The filter is time-varying: each control period it predicts,
then takes every sample that arrived. A late sample is taken where it belongs, by
buffer and replay (as ROS's robot_localization does): the filter keeps the last
periods' priors, inputs and samples, goes back to the period the sample was measured
in, takes it there and predicts forward again over the stored inputs. That costs a
few predictions per late sample (the camera's 40 ms at 20 ms: two) and, unlike state
augmentation, no bigger state, whatever the latencies and rates, and a lost sample
costs nothing. The sway sensors' noise is an angle: the model's length turns it into
the offsets' variance.

The covariance's recursion does not depend on the measured values, only on which
channels each period took: under a periodic pattern (a 25 Hz camera at 200 Hz) it
settles on a cycle of a few matrices. :class:`_Covariances` memoises it: a posterior
that matches (within :data:`SAME_COVARIANCE`) one of the last few computed is kept as a
node, and from a node each prediction and each pattern's gain is computed once; the
filter then costs a few products per period, replays included: one, a period's
prediction and correction composed into one matrix (:class:`_Step`; 16 µs of the step
for 25 as two). A jump, a dropout or a new pattern leaves the cycle and is computed in
full until it is back on it.

A push on the sphere changes its velocity at once, which in one step looks just
like a large sphere force; booked as a disturbance it would shift the lean the MPC
aims for (measured: the push scenario's peak sway doubled, 4.2° → 8.9°). An
innovation beyond ``jump_gate`` standard deviations is therefore taken as a jump:
the state's covariance is opened (and its correlation with the disturbance dropped)
before the sample is taken, so the state follows the measurement and the disturbance
estimate stays. Only the body whose channel jumped is opened: a jump of the sway is the
sphere's (the end-effector where it was); one of the end-effector's position or velocity
is the end-effector's, the sphere where it was, so the sway (the sphere's offset from
the end-effector) takes the opposite horizontal change. Opening the whole state on an
end-effector's jump (what a delay nobody told makes of every push of the force) left the
sway free between a slow camera's samples: the crane's estimate swung by 5–9° while the
true sway was under 1°.
"""

from __future__ import annotations

import functools
import operator
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from controller.plant_models import AnyPlant, plant_model
from controller.settings import ControllerSettings
from model import NU, NX, zoh
from model.sensors import CHANNELS, Sample, Sensors

ND = 5  # disturbances: d_u (3), d_s (2)
SWAY_START = CHANNELS["sway"].start  # the sway's and its rate's components follow
NZ = NX + ND
#: The noise a perfect channel is taken to have (its samples are still a model's
#: state, not the plant's): position m, velocity m/s, sway offset m, its rate m/s.
FLOOR_STD = {"position": 1e-4, "velocity": 1e-3, "sway": 1e-4, "sway_rate": 1e-3}
#: The drift of a period without a plan (read only).
_NO_DRIFT = np.zeros(NX)
_NO_DRIFT.flags.writeable = False
#: A jump (a push) opens the state's variance by this much, per component: m², (m/s)².
JUMP_VARIANCE = np.r_[np.full(3, 1e-4), np.full(3, 1e-2), np.full(2, 1e-4), np.full(2, 1e-1)]


def _openings() -> tuple[np.ndarray, np.ndarray]:
    """The state covariance's openings (10, 10) for a jump of the end-effector (its
    position and velocity by δ, the sway's offset and rate by −δ horizontally: the
    sphere stays) and of the sphere (the sway's offset and rate)."""
    T = np.zeros((NX, 6))  # the state's change per end-effector jump (δp, δv)
    T[:6] = np.eye(6)
    T[SWAY_START : SWAY_START + 2, 0:2] = -np.eye(2)
    T[SWAY_START + 2 : SWAY_START + 4, 3:5] = -np.eye(2)
    end_effector = T @ np.diag(JUMP_VARIANCE[:6]) @ T.T
    sphere = np.diag(np.r_[np.zeros(6), JUMP_VARIANCE[6:]])
    return end_effector, sphere


#: What a jump of the end-effector's channels and of the sway opens (see the module's doc).
EE_OPENING, SPHERE_OPENING = _openings()
#: How far back a late sample may be taken, control periods (older ones are dropped).
MAX_HISTORY = 64
#: Two covariances are the same when they differ by at most this fraction of the
#: largest entry (the gains then differ by about as little).
SAME_COVARIANCE = 1e-8
#: Posteriors computed in full that a new one is compared with (a cycle of the sample
#: pattern up to this many periods long is found).
RECENT_POSTERIORS = 32
#: The most covariances memoised; beyond it the memo starts again.
MAX_NODES = 256


@dataclass(slots=True)
class _Period:
    """One control period of the filter's history.

    Attributes:
        t: its time, s.
        z, P: the prior at t (15,), (15, 15) (before its samples; neither is ever
            changed in place: z may be the filter's estimate too, P shared with the memo).
        node: P's node in the memo (None: not memoised).
        u: the force applied over the period that led to t (3,), N.
        drift: the plan's drift over that period (10,) (zeros: none).
        steps: how many control periods that was (> 1 after skipped states).
        samples: the samples taken at t.
    """

    t: float
    z: np.ndarray
    P: np.ndarray
    node: int | None
    u: np.ndarray
    drift: np.ndarray
    steps: int
    samples: list[Sample] = field(default_factory=list)


@dataclass(frozen=True)
class _Gain:
    """One pattern's correction from one prior: the gain K (15, m), the measured
    components idx (m,), the jump gate's bounds on the innovation (m floats: the check
    is plain Python), the posterior (15, 15) and its node (None: not memoised)."""

    K: np.ndarray
    idx: np.ndarray
    bounds: list[float]
    P: np.ndarray
    node: int | None


#: Where :class:`_Step`'s input v holds the force, the plan's drift, the one and the
#: samples' values (the posterior z first).
_V_U, _V_DRIFT, _V_ONE, _V_Y = NZ, NZ + NU, NZ + NU + NX, NZ + NU + NX + 1


@dataclass(frozen=True)
class _Step:
    """One period's prediction from a posterior node and its correction by a pattern, as
    one product: ``M.dot(v)`` (30 + m,) is [the prior z (15); the innovation (m); the
    posterior z (15)] for ``v`` (29 + m,) = [the posterior z (15); the force u (3) N; the
    plan's drift (10); 1; the samples' values (m)] (its buffer, filled anew each period;
    the offsets :data:`_V_U` …). ``gain`` is the pattern's from the prior node ``prior``.
    The arithmetic of the prediction and the correction one after the other in another
    order, so the same to rounding (fed the same samples, the estimates agree to 1e-11:
    tests/controller/test_lean_step.py); a period whose innovation is beyond the gate (a
    jump) is corrected in full from the product's prior."""

    M: np.ndarray
    v: np.ndarray
    gain: _Gain
    prior: int


def _step_of(A: np.ndarray, B: np.ndarray, u_op: np.ndarray, gain: _Gain, prior: int) -> _Step:
    """The :class:`_Step` of a gain from its prior node ``prior``, for the model A (15, 15),
    B (15, 3), u_op (3,) N (the prediction z⁻ = A z + B u − B u_op + [drift; 0])."""
    m = gain.idx.size
    predict = np.zeros((NZ, _V_Y + m))
    predict[:, :NZ] = A
    predict[:, _V_U:_V_DRIFT] = B
    predict[:NX, _V_DRIFT:_V_ONE] = np.eye(NX)
    predict[:, _V_ONE] = -B.dot(u_op)
    innovation = -predict[gain.idx]  # y − z⁻[idx]
    innovation[:, _V_Y:] = np.eye(m)
    M = np.vstack([predict, innovation, predict + gain.K.dot(innovation)])
    v = np.zeros(_V_Y + m)
    v[_V_ONE] = 1.0
    return _Step(M, v, gain, prior)


class _Covariances:
    """The memo of the filter's covariance recursion (see the module's doc).

    Nodes are covariances kept by number; ``prior[(node, steps)]`` is the node of the
    prediction over ``steps`` periods from a node, ``gain[(node, pattern)]`` the
    correction of a prior node by a pattern of channels (:class:`_Gain`), and
    ``step[(node, pattern)]`` both in one product: one period's prediction from a
    posterior node and its prior's correction by a pattern (:class:`_Step`).
    """

    def __init__(self) -> None:
        self._count = 0  # node numbers are never reused
        self._recent = np.full((RECENT_POSTERIORS, NZ, NZ), np.inf)
        self._recent_node: list[int | None] = [None] * RECENT_POSTERIORS
        self._slot = 0
        self._clear()

    def _clear(self) -> None:
        self.nodes: dict[int, np.ndarray] = {}
        self.prior: dict[tuple[int, int], int] = {}
        self.gain: dict[tuple[int, tuple[str, ...]], _Gain] = {}
        self.step: dict[tuple[int, tuple[str, ...]], _Step] = {}

    def node(self, P: np.ndarray) -> int:
        """Keep P (15, 15) as a new node; returns its number."""
        if len(self.nodes) >= MAX_NODES:  # patterns that never repeat: start again
            self._clear()
        self._count += 1
        self.nodes[self._count] = P
        return self._count

    def posterior(self, P: np.ndarray) -> int:
        """Keep a posterior P (15, 15) as a node and among the recent ones (a full
        correction that gives it again is then memoised at once); returns its number."""
        found = self.node(P)
        self._recent[self._slot] = P
        self._recent_node[self._slot] = found
        self._slot = (self._slot + 1) % RECENT_POSTERIORS
        return found

    def intern(self, P: np.ndarray) -> int | None:
        """The node of a posterior P (15, 15) computed in full: that of the recent one it
        matches (made a node if it was none), else None, and P joins the recent ones."""
        diff = np.abs(self._recent - P).max(axis=(1, 2))
        j = int(np.argmin(diff))
        if diff[j] <= SAME_COVARIANCE * np.abs(P).max():
            found = self._recent_node[j]
            if found is None or found not in self.nodes:
                found = self._recent_node[j] = self.node(self._recent[j].copy())
            return found
        self._recent[self._slot] = P
        self._recent_node[self._slot] = None
        self._slot = (self._slot + 1) % RECENT_POSTERIORS
        return None


@dataclass(frozen=True)
class _FilterModel:
    """What a filter of one plant model, settings and sensors is built on; pure, so built
    once (:func:`_filter_model`) and shared, its arrays read-only.

    Attributes:
        A (15, 15), B (15, 3): the augmented discrete model; u_op (3,): the input at rest.
        Q (15, 15): the process noise. channels: per measured channel, its state indices
            and measurement variances. P0 (15, 15): the steady prior covariance.
        P0_posterior (15, 15): P0 corrected by every measured channel, the steady
            posterior (where a filter that goes on from another's estimate starts).
        steady (13, 5): the steady state [Δx; Δu] per unit disturbance.
    """

    A: np.ndarray
    B: np.ndarray
    u_op: np.ndarray
    Q: np.ndarray
    channels: dict
    P0: np.ndarray
    P0_posterior: np.ndarray
    steady: np.ndarray


@functools.lru_cache(maxsize=128)
def _filter_model(model, settings: ControllerSettings, sensors: Sensors) -> _FilterModel:
    """The filter's model (a DARE and a discretisation, milliseconds): a crane's rope that
    goes back to a length it had, or a re-tune back, costs no rebuild. Kept for many (a
    few kB each): a crane's move prepares the models of every rope length it passes
    through (controller.schedule.Schedule), and its steps build their filters from here."""
    est = settings.estimator
    dt = settings.dt
    linear = model.linear
    B_s = linear.B_load[:, :2]
    Ad, Bd_all = zoh(linear.A, np.hstack([linear.B, B_s]), dt)
    A = np.block([[Ad, Bd_all], [np.zeros((ND, NX)), np.eye(ND)]])  # (15, 15)
    B = np.vstack([Bd_all[:, :NU], np.zeros((ND, NU))])  # (15, 3)
    vel = est.model_std**2
    drift = np.r_[np.full(3, est.force_drift**2 * dt), np.full(2, est.sphere_force_drift**2 * dt)]
    Q = np.diag(
        np.r_[
            np.full(3, 1e-3 * vel),
            np.full(3, vel),
            np.full(2, 1e-3 * vel),
            np.full(2, vel),
            drift if est.enabled else np.zeros(ND),
        ]
    )
    channels = {
        name: (np.arange(NX)[CHANNELS[name]], _variance(name, c, linear.sway_length))
        for name, c in sensors.measured().items()
    }
    # Steady state at the origin for a disturbance d: (Ad − I) x + Bd u = −B_dist d,
    # position = 0; unknowns [x; u]. Rows: 10 dynamics + 3 position pins.
    lhs = np.zeros((NX + 3, NX + NU))
    lhs[:NX, :NX] = Ad - np.eye(NX)
    lhs[:NX, NX:] = Bd_all[:, :NU]
    lhs[NX:, :3] = np.eye(3)
    rhs = np.vstack([-Bd_all, np.zeros((3, ND))])
    steady = np.linalg.lstsq(lhs, rhs, rcond=None)[0]  # (13, 5): [Δx; Δu] per d
    if not est.enabled:
        steady[:] = 0.0
    P0 = _steady_covariance(A, Q, channels)
    posterior = _corrected(P0, *_every_channel(channels))[1]
    fixed = _FilterModel(A, B, linear.u_op.copy(), Q, channels, P0, posterior, steady)
    for value in (fixed.A, fixed.B, fixed.u_op, fixed.Q, fixed.P0, posterior, fixed.steady):
        value.flags.writeable = False
    return fixed


def _every_channel(channels: dict) -> tuple[np.ndarray, np.ndarray]:
    """The state components (m,) every measured channel measures, and their
    variances (m,)."""
    return (
        np.concatenate([idx for idx, _ in channels.values()]),
        np.concatenate([r for _, r in channels.values()]),
    )


def _corrected(P: np.ndarray, idx: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Kalman correction of a prior covariance P (15, 15) by a measurement of the
    components idx (m,) with variances R (m,): the gain K (15, m) and the posterior
    covariance (15, 15) (symmetrised)."""
    S = P[np.ix_(idx, idx)] + np.diag(R)
    PC = P[:, idx]  # (15, m)
    K = np.linalg.solve(S, PC.T).T  # (15, m): S is symmetric
    P = P - K @ PC.T
    return K, 0.5 * (P + P.T)


def _steady_covariance(A: np.ndarray, Q: np.ndarray, channels: dict) -> np.ndarray:
    """The prior covariance (15, 15) of a filter taking every measured channel each
    period (the DARE's): where the filter starts, and stays with a perfect sensor."""
    idx, R = _every_channel(channels)
    C = np.zeros((idx.size, NZ))
    C[np.arange(idx.size), idx] = 1.0
    try:
        return scipy.linalg.solve_discrete_are(A.T, C.T, Q, np.diag(R))
    except (np.linalg.LinAlgError, ValueError):  # not detectable from these channels
        return np.diag(np.r_[np.full(NX, 1e-2), np.full(ND, 1.0)])


class DisturbanceEstimator:
    """Kalman filter on ``[x (10); d_u (3); d_s (2)]`` for one plant, settings and sensors.

    Args:
        plant: the model's plant (its parameters or model: controller.plant_models).
        settings: the controller's settings (dt, estimator).
        sensors: the rig's sensors as the datasheet gives them (noise, quantum, which
            channels are measured).
    """

    def __init__(
        self,
        plant: AnyPlant,
        settings: ControllerSettings,
        sensors: Sensors,
    ):
        self.dt = settings.dt
        fixed = _filter_model(plant_model(plant), settings, sensors)
        self.A, self.B, self.u_op, self.Q = fixed.A, fixed.B, fixed.u_op, fixed.Q
        self._channels, self.P0, self.steady = fixed.channels, fixed.P0, fixed.steady
        self._P0_posterior = fixed.P0_posterior
        self._gate = settings.estimator.jump_gate
        self.z: np.ndarray | None = None
        self.t: float | None = None  # the time of z, s
        self._memo = _Covariances()
        self.P = self.P0
        self._node: int | None = self._memo.node(self.P0)  # P's node in the memo
        self._history: deque[_Period] = deque(maxlen=MAX_HISTORY)
        self._rows: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}  # idx, R
        self.jumps = 0  # samples that were taken as jumps of the state
        self.sway_jumps = 0  # those of them that the sway samples showed (a push)

    @property
    def disturbance(self) -> np.ndarray:
        """[d_u (3) N, d_s (2) N], the current estimate (zeros before the first update)."""
        return np.zeros(ND) if self.z is None else self.z[NX:].copy()

    @property
    def state(self) -> np.ndarray | None:
        """The current state estimate (10,) (None before the first update)."""
        return None if self.z is None else self.z[:NX].copy()

    def plant_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """The model's discretisation at dt: A (10, 10), B (10, 3)."""
        return self.A[:NX, :NX].copy(), self.B[:NX].copy()

    def reset(self, x: np.ndarray) -> None:
        """Start from state x (10,) with no disturbance and the steady covariance."""
        self.z = np.r_[np.asarray(x, dtype=float), np.zeros(ND)]
        self.t = None
        self.P = self.P0
        self._node = self._memo.node(self.P0)
        self._history.clear()

    def continue_from(self, other: DisturbanceEstimator, disturbance: bool = True) -> None:
        """Go on from another filter's estimate and time (a re-tune keeps what was
        learnt); this one's covariance, its own model's. ``disturbance`` False: not its
        disturbance, which a new model makes stale (it held that model's error).

        The other's estimate at its time is a posterior (its samples taken), so this
        filter starts from its own model's steady posterior there, not its prior P0: the
        next update's prediction then gives P0 again, and its correction this posterior,
        which the memo knows: one full correction (from P0, one period too many, the
        crane's rope switches took 15–58 periods of full corrections to settle)."""
        self.z = None if other.z is None else other.z.copy()
        if self.z is not None and not disturbance:
            self.z[NX:] = 0.0
        self.t = other.t
        if self.t is not None:
            self.P = self._P0_posterior
            self._node = self._memo.posterior(self.P)
        self.jumps = other.jumps
        self.sway_jumps = other.sway_jumps

    def initial_state(
        self, samples: Iterable[Sample], base: np.ndarray | None = None
    ) -> np.ndarray:
        """A state (10,) from one period's samples: what they measure, ``base`` (10,)
        elsewhere (default zeros: a rig starts at rest)."""
        x = np.zeros(NX) if base is None else np.array(base, dtype=float)
        for sample in samples:
            if sample.channel in self._channels:
                x[CHANNELS[sample.channel]] = sample.values
        return x

    def update(
        self,
        t: float,
        samples: Iterable[Sample],
        u_applied: np.ndarray,
        drift: np.ndarray | None = None,
    ) -> np.ndarray:
        """Predict to time t (s) under u_applied (3,) N, held since the last update, and
        take the samples that arrived (late ones where they were measured). Returns the
        estimate [x (10); d (5)] at t (15,): the filter's own array (read it, do not change
        it).

        ``drift`` (10,) is what the nonlinear plant does beyond the linear model over
        the period along a planned trajectory, ``x*ₖ₊₁ − A x*ₖ − B (u*ₖ − u_op)``: with
        it the prediction is linear about the plan, not about the equilibrium, so a
        large planned lean is not booked as a disturbance.
        """
        channels = self._channels
        samples = [s for s in samples if s.channel in channels]
        if self.z is None:
            self.reset(self.initial_state(samples))
        steps = 0 if self.t is None else max(0, round((t - self.t) / self.dt))
        history = self._history
        new_period = not (history and steps == 0)  # else the same period again: its new samples
        half = 0.5 * self.dt + 1e-9  # a sample belongs to the period it is this near
        if new_period:
            u = np.asarray(u_applied, dtype=float)
            drift = _NO_DRIFT if drift is None else np.asarray(drift, dtype=float)
            if steps == 1 and self._step(t, samples, u, drift, t - half):
                return self.z
            if steps:
                self._predict(u, drift, steps)
            history.append(_Period(t, self.z, self.P, self._node, u, drift, steps))
        self.t = t
        newest = len(history) - 1
        oldest = newest + 1
        now = history[newest].t - half
        for sample in samples:
            if sample.t > now:  # now (or stamped a little ahead of the state: now)
                j = newest
            else:
                j = self._period_of(sample.t, half)
                if j is None:  # older than the history: too late to take
                    continue
            history[j].samples.append(sample)
            oldest = min(oldest, j)
        if oldest == newest and new_period:  # the filter holds the new period's prior
            self._correct(history[newest].samples)
        elif oldest <= newest:
            self._replay(oldest)
        return self.z

    def reinput(self, force_at: Callable[[float], np.ndarray]) -> np.ndarray:
        """The forces that acted were others than the filter was given (a delay found to
        be another): each period kept takes ``force_at(its time)`` (3,) N as the force
        that led to it, and the filter is run again from the oldest (its prior stays).
        Returns the estimate now (15,)."""
        history = self._history
        for i in range(1, len(history)):
            history[i].u = np.asarray(force_at(history[i].t), dtype=float)
        if history:
            counted = self.jumps, self.sway_jumps  # the samples' jumps, counted when taken
            self._replay(0)
            self.jumps, self.sway_jumps = counted  # (a new sway jump would drop the fit's window)
        return self.z

    def predict_ahead(self, inputs: np.ndarray, drifts=None) -> np.ndarray:
        """The estimate (15,) after the forces ``inputs`` (n, 3) N act for one period each
        (and the plan's drifts, n of (10,) or None), from the current one; the filter is
        unchanged."""
        z = self.z.copy()
        for i, u in enumerate(inputs):
            z = self.A.dot(z) + self.B.dot(u - self.u_op)
            if drifts is not None and drifts[i] is not None:
                x = z[:NX]
                x += drifts[i]
        return z

    # -- internals ----------------------------------------------------------------------
    def _step(
        self, t: float, samples: list[Sample], u: np.ndarray, drift: np.ndarray, now: float
    ) -> bool:
        """A new period at t s, one after the last, in one product if its samples were all
        measured after ``now`` s (none late) and the memo has it (:meth:`_stepped`).
        Returns whether it did (else nothing changed)."""
        for sample in samples:
            if sample.t <= now:
                return False
        stepped = self._stepped(samples, u, drift)
        if stepped is None:
            return False
        out, step = stepped
        period = _Period(
            t, out[:NZ], self._memo.nodes[step.prior], step.prior, u, drift, 1, samples
        )
        self._history.append(period)
        self.t = t
        self._take(out, step, period)
        return True

    def _stepped(
        self, samples: list[Sample], u: np.ndarray, drift: np.ndarray
    ) -> tuple[np.ndarray, _Step] | None:
        """One period's prediction from the posterior (the force u (3,) N and the plan's
        drift (10,)) and its correction by ``samples``, as one product (:class:`_Step`):
        its output (30 + m,) and the step; None if the memo has no such step (the
        posterior is no node, the prediction or the gain is not memoised) or there is no
        sample."""
        if not samples:
            return None
        memo, node = self._memo, self._node
        pattern = tuple([s.channel for s in samples])
        step = memo.step.get((node, pattern))
        if step is None:  # (kept until the memo starts again, as the nodes it reads)
            prior = memo.prior.get((node, 1))
            gain = memo.gain.get((prior, pattern))
            if gain is None or prior not in memo.nodes:
                return None
            step = memo.step[(node, pattern)] = _step_of(self.A, self.B, self.u_op, gain, prior)
        v = step.v
        v[:NZ] = self.z
        v[_V_U:_V_DRIFT] = u
        v[_V_DRIFT:_V_ONE] = drift
        v[_V_Y:] = [value for s in samples for value in s.values]
        return step.M.dot(v), step  # ndarray.dot: as @, without the matmul ufunc's dispatch

    def _take(self, out: np.ndarray, step: _Step, period: _Period) -> None:
        """The posterior of a :meth:`_stepped` period (its prior already in ``period``):
        the product's, or, if an innovation is beyond the gate, the full correction."""
        gain = step.gain
        m = gain.idx.size
        if any(map(operator.lt, gain.bounds, map(abs, out[NZ : NZ + m].tolist()))):
            self.z, self.P, self._node = period.z, period.P, period.node  # a jump: in full
            self._correct_in_full(tuple([s.channel for s in period.samples]), step.v[_V_Y:].copy())
        else:
            self.z = out[NZ + m :]
            self.P, self._node = gain.P, gain.node

    def _period_of(self, t: float, half: float) -> int | None:
        """The history's period a sample measured at t belongs to (the nearest; ``half``:
        half a period, s, of which t lies at least as far before the newest's time), or
        None if it is older than the history."""
        history = self._history
        for j in range(len(history) - 1, -1, -1):
            if abs(history[j].t - t) <= half:
                return j
            if history[j].t < t:
                return j + 1 if j + 1 < len(history) else j
        return None

    def _predict(self, u: np.ndarray, drift: np.ndarray, steps: int) -> None:
        """Predict the estimate and its covariance over ``steps`` periods of u (3,) N and
        the plan's drift (10,)."""
        A = self.A
        # ndarray.dot: the same product as @, without the matmul ufunc's dispatch (1 µs)
        du = self.B.dot(u - self.u_op)
        z = self.z
        for _ in range(steps):
            z = A.dot(z) + du
            x = z[:NX]
            x += drift  # in place (z[:NX] += drift would also write the view back)
        self.z = z
        memo, node = self._memo, self._node
        prior = None if node is None else memo.prior.get((node, steps))
        if prior is not None and prior in memo.nodes:
            self.P, self._node = memo.nodes[prior], prior
            return
        P = self.P
        for _ in range(steps):
            P = A @ P @ A.T + self.Q
        self.P = P
        if node is not None:  # from a node, the prediction is one too
            self._node = memo.prior[(node, steps)] = memo.node(P)

    def _replay(self, j: int) -> None:
        """Re-run the filter from period j's prior to now, taking every period's samples."""
        history = self._history
        period = history[j]
        self.z, self.P, self._node = period.z, period.P, period.node
        self._correct(period.samples)
        for i in range(j + 1, len(history)):
            period = history[i]
            stepped = (
                self._stepped(period.samples, period.u, period.drift) if period.steps == 1 else None
            )
            if stepped is not None:
                out, step = stepped
                period.z, period.node = out[:NZ], step.prior
                period.P = self._memo.nodes[step.prior]
                self._take(out, step, period)
                continue
            self._predict(period.u, period.drift, period.steps)
            period.z, period.P, period.node = self.z, self.P, self._node
            self._correct(period.samples)

    def _correct(self, samples: list[Sample]) -> None:
        """Take one period's samples, all at once (one gain)."""
        if not samples:
            return
        pattern = tuple([s.channel for s in samples])
        y = np.array([v for s in samples for v in s.values])
        memo, prior_node = self._memo, self._node
        gain = None if prior_node is None else memo.gain.get((prior_node, pattern))
        if gain is not None:
            innovation = y - self.z[gain.idx]
            if not any(map(operator.lt, gain.bounds, map(abs, innovation.tolist()))):
                self.z = self.z + gain.K.dot(innovation)
                self.P, self._node = gain.P, gain.node
                return
        self._correct_in_full(pattern, y)

    def _correct_in_full(self, pattern: tuple[str, ...], y: np.ndarray) -> None:
        """Take one period's samples of the channels ``pattern``, their values y (m,), by
        the Kalman correction from the prior, its gain memoised if its posterior is."""
        memo, prior_node = self._memo, self._node
        idx, R = self._rows_of(pattern)
        innovation = y - self.z[idx]
        P = self.P
        bounds = self._gate * np.sqrt(P[idx, idx] + R)  # the innovation's std devs
        beyond = np.abs(innovation) > bounds
        jump = bool(beyond.any())
        if jump:
            self.jumps += 1  # a push: open the body's state, keep the disturbance
            sphere = bool(beyond[idx >= SWAY_START].any())
            self.sway_jumps += sphere
            P = P.copy()
            if sphere:
                P[:NX, :NX] += SPHERE_OPENING
            if beyond[idx < SWAY_START].any():
                P[:NX, :NX] += EE_OPENING
            P[:NX, NX:] = 0.0
            P[NX:, :NX] = 0.0
        K, P = _corrected(P, idx, R)
        self.z = self.z + K.dot(innovation)
        node = None if jump else memo.intern(P)
        if node is not None:
            P = memo.nodes[node]
            if prior_node is not None:
                memo.gain[(prior_node, pattern)] = _Gain(K, idx, bounds.tolist(), P, node)
        self.P, self._node = P, node

    def _rows_of(self, pattern: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
        """The state components (m,) a pattern of channels measures and their variances
        (m,)."""
        rows = self._rows.get(pattern)
        if rows is None:
            channels = [self._channels[name] for name in pattern]
            rows = self._rows[pattern] = (
                np.concatenate([idx for idx, _ in channels]),
                np.concatenate([variance for _, variance in channels]),
            )
        return rows


def _variance(name: str, channel, length: float) -> np.ndarray:
    """A channel's measurement variance in the state's units, per value: the datasheet's
    noise and quantisation (uniform: q²/12) over the floor; the sway's angles as offsets
    of the model's pole."""
    scale = length if name in ("sway", "sway_rate") else 1.0
    sensor = (scale * channel.std) ** 2 + (scale * channel.quantum) ** 2 / 12.0
    n = CHANNELS[name].stop - CHANNELS[name].start
    return np.full(n, FLOOR_STD[name] ** 2 + sensor)


__all__ = ["ND", "NZ", "DisturbanceEstimator"]
