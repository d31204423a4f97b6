"""The anti-sway MPC: a planned payload path in, force out, with fallbacks and stats.

Each move is planned for the payload (controller/reference.py: Ruckig, then two moving
averages); the pendulum's flat output (model/flatness.py) turns that path into the
state and force trajectory the plant can follow with the load arriving still. The MPC
works in deviation coordinates about that plan: its unconstrained optimum is the plan's
force plus the DARE gain on the deviation, and its QP (controller/qp.py) adds only what
the constraints need. A move's plan is filled on the control grid in chunks as the
steps reach it (_Plan), and one product of precomposed maps gives each step its
estimator update, its constraints' bound shift and its force (_step_maps); when no
constraint can bind, OSQP is not called at all. The length estimate
(controller/adaptation.py) offers a new model through :meth:`plant_estimate`; applying
it bends the plan to start from where the payload is. ``plan.payload: false`` gives the
first landing's controller: the end-effector's Ruckig path with a feed-forward sway.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from controller.adaptation import LengthEstimator
from controller.delay import DelayIdentifier
from controller.estimator import ND, NZ, DisturbanceEstimator
from controller.laws import ControlLaw
from controller.qp import NU, NX, NXI, ROW_KINDS, CondensedQP
from controller.reference import (
    Reference,
    TargetError,
    horizontal_accel_cap,
    payload_shaping,
)
from controller.settings import ControllerSettings, ReferenceLimits
from controller.solver import UPDATABLE, QPSolver, osqp_settings
from model import POS, SWAY, SWAY_RATE, VEL, PlantParams
from model.flatness import flat_output, flat_states, path_point
from model.sensors import CHANNELS, Sample, Sensors

#: Velocities and sway offsets/rates beyond this are not a state of the rig, m/s or m.
MAX_RATE = 100.0
#: Replans at half the acceleration before a move that leaves the workspace is refused.
WORKSPACE_RETRIES = 4
#: The fewest plan stages filled at once (see _Plan).
PLAN_CHUNK = 64
#: The spacing of the samples on which a move's end-effector path is checked against
#: the workspace, s (the control period if longer).
WORKSPACE_CHECK_S = 0.005
#: The shortest correction of the plan after the model changed, s.
CORRECTION_MIN_S = 0.5
#: Where the plan's part ξ* of ξ₀ starts in the step's vector w (after x̂, d̂, u_prev).
W_PLAN = NX + ND + NU
#: The step's input s = [ẑ (15); u_prev (3); 1; ξ* (13)]: its parts.
S_Z, S_U, S_ONE, S_PLAN = slice(0, NZ), slice(NZ, NZ + NU), NZ + NU, NZ + NU + 1
S_SIZE = S_PLAN + NXI
#: A constraint is active when its multiplier exceeds this (OSQP's y, unscaled).
ACTIVE_TOL = 1e-6


@dataclass(slots=True)
class StepStats:
    """What one step did.

    Attributes:
        t: the step's time, s.
        law: which law produced the force: ``"mpc"`` (OSQP's solution), ``"shifted"``
            (the previous plan shifted by one stage, when OSQP failed) or ``"lqr"``
            (the unconstrained optimum — the LQR law of the same weights with the
            reference's preview — when there was no plan to shift).
        status: OSQP's status string ("solved" when OSQP was not needed).
        iterations: ADMM iterations (0: no constraint could bind, so the unconstrained
            optimum was the QP's and OSQP was not called).
        solve_time_us: OSQP's own run time (update excluded; 0 when not called), µs.
        cost: the QP's objective value (without the constant part).
        active: names of the constraint groups that bind: force, sway, workspace, velocity.
        slack: the largest soft-constraint violation, as a fraction of its limit.
        u: the force returned, N (3,).
        reference_done: whether the reference has reached its target.
        disturbance: the estimated [d_u (3) N on the end-effector, d_s (2) N on the
            sphere] (zeros with the estimator off).
        delay_steps: the command delay compensated, control periods.
    """

    t: float
    law: ControlLaw
    status: str
    iterations: int
    solve_time_us: float
    cost: float
    active: tuple[str, ...]
    slack: float
    u: tuple[float, float, float]
    reference_done: bool
    disturbance: tuple[float, ...]
    delay_steps: int = 0


@dataclass
class _Plan:
    """A move's plan on the control grid, which each step reads its terms from.

    Step k (0 ≤ k < steps; k = −1: at rest at the path's end) reads its window of
    N+1 stages from ``start(k)``; its terms cost a gather of two entries per QP row
    and a few small products (:meth:`AntiSwayController._plan_terms`). The move's
    stages are filled from the start in chunks of at least PLAN_CHUNK as the steps
    reach them (:meth:`AntiSwayController._fill`), so a replan costs no flat map of
    the whole move; the rest stages are filled at once.

    Attributes:
        key: what it was computed for (:meth:`AntiSwayController._plan_key`).
        stage_rows (n, 13): the stages [x*_i; u*_i − u_op], n = steps + 2N + 1: the
            move's steps + N, then N+1 at rest.
        states (n, 10), du (n, 3), stages (13n,): views of them (states, held forces
            less u_op; flattened, for the QP's plan_index).
        drift (steps + 1, 10) or None: the plan's nonlinear drift per step (the last
            row: at rest), for the estimator.
        steps: the steps on the move's grid.
        rest: the first stage of the rest window (n − N − 1).
        start_time, end_time: the reference's move, s (when it was planned).
        filled: the move's stages [0, filled) are filled (rest ones always).
    """

    key: tuple
    stage_rows: np.ndarray
    drift: np.ndarray | None
    steps: int
    rest: int
    start_time: float
    end_time: float
    filled: int = 0

    states: np.ndarray = field(init=False)
    du: np.ndarray = field(init=False)
    stages: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.states = self.stage_rows[:, :NX]
        self.du = self.stage_rows[:, NX:]
        self.stages = self.stage_rows.reshape(-1)

    def start(self, k: int) -> int:
        """The first stage of step k's window (k = −1: the rest window)."""
        return k if k >= 0 else self.rest


@dataclass
class Tuning:
    """A re-tune prepared off the control loop (see :meth:`AntiSwayController.prepare`)."""

    settings: ControllerSettings
    qp: CondensedQP
    estimator: DisturbanceEstimator | None
    solver: QPSolver | None = field(default=None)  # a new solver when the QP's shape changed
    plant: PlantParams | None = field(default=None)  # the model it was built for


class AntiSwayController:
    """MPC that moves the end-effector along a Ruckig reference while damping the sway.

    Args:
        plant: the model's plant parameters (what the controller believes).
        settings: the controller's settings.
        sensors: the rig's sensors, as their datasheets give them (default: perfect).
        adapt_in_step: apply the length estimate's model in :meth:`step` as soon as it
            is trusted (the library's loop); False: the caller prepares and applies it
            off the loop (:meth:`plant_estimate`, which also fits the length's windows
            there, :meth:`prepare`, :meth:`apply`).

    Use: ``set_target(position)``, then ``u = step(t, y)`` once per control period with
    what the sensors delivered: their :class:`model.sensors.Sample` s (``Simulator.measure()``)
    or a whole measured state (10,); ``stats`` describes the last step and ``estimate``
    the state it acted on. ``solver`` is the QP solver the step calls
    (:class:`controller.solver.QPSolver`'s methods); a drop-in with the same methods may
    replace it (bench/codegen.py records the QPs).
    """

    def __init__(
        self,
        plant: PlantParams,
        settings: ControllerSettings,
        sensors: Sensors | None = None,
        *,
        adapt_in_step: bool = True,
    ):
        self.plant = plant
        self.settings = settings
        self.sensors = sensors or Sensors()
        self.qp = CondensedQP(plant, settings)
        self.solver = self._new_solver(self.qp, settings)
        self.estimator = DisturbanceEstimator(plant, settings, self.sensors)
        self.reference = build_reference(plant, settings)
        measured = self.sensors.measured()
        sway = measured.get("sway")
        self._length = (
            LengthEstimator(
                plant,
                math.hypot(sway.std, sway.quantum / math.sqrt(12.0)),
                deferred=not adapt_in_step,
            )
            if settings.plan.payload
            and settings.plan.adapt_length
            and "sway" in measured
            and "position" in measured
            else None
        )
        self._adapt_in_step = adapt_in_step
        self._prior_length = plant.l
        self._jumps = 0
        delay = settings.delay
        max_steps = max(delay.steps, math.ceil(delay.max_s / settings.dt - 1e-9))
        self._delay = (
            DelayIdentifier(*self.estimator.plant_matrices(), settings.dt, max_steps, delay.steps)
            if delay.identify and _every_period(measured, settings.dt)
            else None
        )
        self._delay_steps = delay.steps
        #: Whether the forces this controller returns act on the rig (False: a hot standby's
        #: do not, so they say nothing of the delay; its measurement pauses).
        self.forces_act = True
        # the forces sent, newest first: the estimator's input, the prediction over the
        # delay and the delay's measurement read them (max_steps + 2 of them)
        self._sent: collections.deque[np.ndarray] = collections.deque(
            [self.qp.u_op.copy() for _ in range(max_steps + 2)], maxlen=max_steps + 2
        )
        self._plan: _Plan | None = None  # the move's plan on the control grid
        self._plan_k = 0  # the row of the last step
        self._qp_generation = 0  # counts QPs applied (the plan terms depend on the QP)
        self._x: np.ndarray | None = None  # the estimate the last step acted on
        #: Why the target given before the first step was refused there (None: it was not).
        self.target_error: str | None = None
        self._started = False
        self._pending: tuple[np.ndarray, ReferenceLimits | None] | None = None
        self._t = 0.0
        self._solved: tuple[np.ndarray, np.ndarray] | None = None  # last solve's (v_ff, δb)
        self._plan_v: np.ndarray | None = None  # the plan's v when not the solved one
        self._zero_z = np.zeros(self.qp.A.shape[1])
        self._zero_db = np.zeros(self.qp.nb)
        self._sway_gain = _sway_gain(plant)
        self._s = np.zeros(S_SIZE)
        self._s[S_ONE] = 1.0
        self._z = np.zeros(NZ)  # the last step's ẑ (at the time its force acts)
        self._buffers(self.qp)
        self._affine_maps()
        self._sane_bounds(settings)
        self._plan_age = 0
        self._active_last = False
        self.stats: StepStats | None = None

    # -- targets ------------------------------------------------------------------
    def set_target(self, position, limits: ReferenceLimits | None = None, t: float | None = None):
        """Move to ``position`` (3,) m; replans from the reference's current state.

        Args:
            position: target, inside the workspace.
            limits: optional per-move velocity/acceleration/jerk limits.
            t: the time of the request, s (default: the last step's time).

        Returns:
            The move's duration, s (None before the first step: it is planned then).

        Raises:
            TargetError: outside the workspace, malformed, or not plannable.
        """
        target = self.reference.check_target(position)
        if not self._started:
            self._pending = (target, limits)
            return None
        return self._plan_move(self._t if t is None else t, target, limits)

    def _plan_move(self, t: float, target: np.ndarray, limits: ReferenceLimits | None) -> float:
        """Plan a move; with the payload plan, also the end-effector's path, which must
        stay in the workspace too (the inverted pole's end-effector overshoots its payload
        by up to l·a/g when braking, and backs off as much when starting). A move that
        would leave it is replanned with half the acceleration and jerk, up to
        WORKSPACE_RETRIES times, then refused; a refusal leaves the reference as it was.
        """
        ref = self.reference
        if not self.settings.plan.payload:
            return ref.set_target(t, target, limits)
        before = ref.snapshot()
        move = limits or self.settings.reference
        for _ in range(WORKSPACE_RETRIES + 1):
            duration = ref.set_target(t, target, move)
            outside = self._outside_workspace(self._checked_path())
            if outside is None:
                return duration
            ref.restore(before)  # its version too: the plan it had is current again
            move = ReferenceLimits(
                move.velocity,
                tuple(0.5 * a for a in move.acceleration),
                tuple(0.5 * j for j in move.jerk),
            )
        raise TargetError(
            f"the end-effector's path to this target would leave the workspace ({outside}), "
            f"even at 1/{2**WORKSPACE_RETRIES} of the acceleration: the pole's lead needs room"
        )

    def _outside_workspace(self, states: np.ndarray) -> str | None:
        """Where the planned end-effector positions (n, 10) leave the workspace, or None."""
        lim = self.settings.limits
        lo, hi = states[:, :3].min(axis=0), states[:, :3].max(axis=0)
        out = [
            f"{axis} spans [{a:.4g}, {b:.4g}], the workspace [{low}, {high}]"
            for axis, a, b, low, high in zip(
                "xyz", lo, hi, lim.workspace_min, lim.workspace_max, strict=True
            )
            if a < low - 1e-6 or b > high + 1e-6
        ]
        return "; ".join(out) or None

    def _checked(self, x) -> np.ndarray:
        """x as a (10,) array if it is a state this rig can be in; ValueError otherwise."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape == (NX,) and ((self._sane_lo <= x) & (x <= self._sane_hi)).all():
            return x  # NaN fails every comparison, inf the box
        if x.shape != (NX,) or not np.isfinite(x).all():
            raise ValueError(f"state must be {NX} finite numbers (got {x.tolist()})")
        raise ValueError(
            f"state {x.tolist()} is not one this rig can be in: its position is beyond "
            f"the workspace by more than the workspace's size, or a rate beyond {MAX_RATE}"
        )

    def _sane_bounds(self, settings: ControllerSettings) -> None:
        """The box a measured state must lie in to be acted on (10,) each: the workspace
        extended by its size on each side, rates below MAX_RATE."""
        lo = np.asarray(settings.limits.workspace_min, dtype=float)
        hi = np.asarray(settings.limits.workspace_max, dtype=float)
        self._sane_lo = np.r_[2 * lo - hi, np.full(NX - 3, -MAX_RATE)]
        self._sane_hi = np.r_[2 * hi - lo, np.full(NX - 3, MAX_RATE)]
        self._bounds = {  # per channel, as lists (a sample's check is plain Python)
            name: (self._sane_lo[part].tolist(), self._sane_hi[part].tolist())
            for name, part in CHANNELS.items()
        }

    def _buffers(self, qp: CondensedQP) -> None:
        """The reference vector r̄ = [x_ref (N+1, 10), u_ref (N, 3)] and its views."""
        self._ref = np.zeros(qp.n_ref)
        self._ref_x = self._ref[: NX * (qp.N + 1)].reshape(qp.N + 1, NX)
        self._ref_u = self._ref[NX * (qp.N + 1) :].reshape(qp.N, NU)
        self._ff_cache: tuple | None = None
        self._zero_v = np.zeros(NU * qp.N)

    def reset(self, t: float, y) -> None:
        """Restart the reference from what the sensors show (samples, or a state (10,)),
        e.g. after a watchdog fault: the estimator starts again from these samples (the
        last estimate where they say nothing).

        Raises:
            ValueError: y is not a measurement of a state this rig can be in (see
                :meth:`step`).
        """
        samples = self._samples(t, y)
        est = self.estimator
        base = est.state if est.state is not None else np.zeros(NX)
        est.reset(self._checked(est.initial_state(samples, base)))
        est.update(t, samples, self.qp.u_op)
        x = est.state
        self.reference.reset(t, *plan_start(self.plant, self.settings, x))
        if self._length is not None:
            self._length.reset()
        self._plan_ahead()
        for u in self._sent:  # the last forces are stale after a gap
            u[:] = self.qp.u_op
        self._solved = None
        self._active_last = False
        self._started = True
        self._t, self._x = t, x

    @property
    def estimate(self) -> np.ndarray | None:
        """The state estimate (10,) the last step acted on: at the time its force acts
        (the step's t plus the compensated delay); None before the first step."""
        return None if self._x is None else self._x.copy()

    @property
    def delay_steps(self) -> int:
        """The command delay compensated now, control periods."""
        return self._delay_steps

    def set_delay(self, steps: int) -> None:
        """Compensate a command delay of ``steps`` control periods (told, e.g. the link's);
        with ``delay.identify`` the measured one replaces it when the data disagree."""
        if steps < 0:
            raise ValueError(f"delay steps must be >= 0 (got {steps})")
        steps = min(steps, len(self._sent) - 2)
        self._delay_steps = steps
        if self._delay is not None:
            self._delay.steps = steps

    def force_applied(self, u) -> None:
        """The force (3,) N the rig held in place of the one the last step returned (a
        hot standby's: the active controller's), for the estimator's next prediction."""
        self._sent[0] = np.array(u, dtype=float)

    # -- the step -----------------------------------------------------------------
    def step(self, t: float, y) -> np.ndarray:
        """The force (3,) N to send at time t s, for what the sensors delivered since the
        last step: a sequence of :class:`model.sensors.Sample` (each stamped with its
        measurement time), or a whole measured state (10,) (all channels, exact, now).

        Raises:
            ValueError: a malformed sample or state, or one this rig cannot be in.
        """
        samples = self._samples(t, y)
        qp = self.qp
        if not self._started:
            self.reset(t, samples)
            samples = ()
            if self._pending is not None:
                try:
                    self._plan_move(t, *self._pending)
                except TargetError as exc:  # known only now, from the measured start
                    self.target_error = str(exc)
                self._pending = None
        dt = self.settings.dt
        est = self.estimator
        d = self._delay_steps
        z = est.update(t, samples, self._sent[d], self._drift_at(t - dt))
        if self._delay is not None:
            velocity = self._velocity_now(t, samples) if self.forces_act else None
            d = self._delay_steps = self._delay.update(velocity, z[:NX], self._sent)
        if self._length is not None:
            if est.jumps != self._jumps:  # a push: not the pendulum's own motion
                self._jumps = est.jumps
                self._length.reset()
            self._length.update(samples)
        if d:  # the state when this force acts: the forces sent meanwhile act first
            inputs = np.array([self._sent[i] for i in range(d - 1, -1, -1)])
            drifts = [self._drift_at(t + i * dt) for i in range(d)]
            z = est.predict_ahead(inputs, drifts)
        t_act = t + d * dt
        self._checked(z[:NX])
        self._t = t_act
        self._x = z[:NX].copy()
        self._z = z
        # One product gives the rows' bound shift and the force: both are affine in
        # s = [ẑ (15), u_prev (3), 1, ξ* (13)] (see _step_maps).
        s = self._s
        s[S_Z] = z
        s[S_U] = self._sent[0]
        if self.settings.plan.payload:
            v_ff, shift_ff, u_ff = self._plan_terms(t_act)  # sets ξ*
        else:
            v_ff, shift_ff = self._feed_forward(t_act)
            u_ff = None
        out = self._maps @ s
        m = qp.l0.shape[0]
        shift = out[:m]
        shift += shift_ff
        lower = qp.l0 - shift
        upper = qp.u0 - shift
        active: tuple[str, ...] = ()
        slack = 0.0
        N = qp.N
        if lower.max() <= 0.0 <= upper.min():
            # No correction and no slack meet every row: the QP's unconstrained optimum
            # (its q is zero) is feasible, hence optimal, and OSQP is not needed.
            result = None
            law = "mpc"
            self._solved = (v_ff, self._zero_db)
            self._plan_v, self._plan_age = None, 0
            first = v_ff[:NU]
            self._active_last = False
        else:
            self.solver.update_bounds(lower, upper)
            if not self._active_last:
                self.solver.warm_start(x=self._zero_z, y=qp.y_rest)
            result = self.solver.solve()
            if result.solved:
                law = "mpc"
                # The plan v = v_ff + M δb is built only when asked for (plan(), a
                # fallback); the first block is one stage, so the force needs δb[:3] only.
                self._solved = (v_ff, result.x[: qp.nb].copy())
                self._plan_v, self._plan_age = None, 0
                first = v_ff[:NU] + self._solved[1][:NU]
                active, slack = self._active(result.x, result.y)
                self._active_last = bool(active) or slack > 0
            elif self._solved is not None and self._plan_age < N - 1:
                self._plan_age += 1
                k = NU * self._plan_age
                v = self._inputs(*self._solved)
                self._plan_v = np.concatenate([v[k:], np.zeros(k)])
                first = self._plan_v[:NU]
                law = "shifted"
            else:
                self._solved, self._plan_v = None, v_ff
                first = v_ff[:NU]
                law = "lqr"
            if law != "mpc":
                # Keep OSQP's last iterate as the next warm start: the iterations of
                # consecutive hard steps add up instead of restarting from zero.
                self._active_last = True
        u = out[m:]
        u += first
        if u_ff is not None:
            u += u_ff
        np.minimum(np.maximum(u, qp.force_min, out=u), qp.force_max, out=u)
        self._sent.appendleft(u.copy())
        self.stats = StepStats(
            t=t,
            law=law,
            status="solved" if result is None else result.status,
            iterations=0 if result is None else result.iterations,
            solve_time_us=0.0 if result is None else result.run_time * 1e6,
            cost=0.0 if result is None else result.objective if law == "mpc" else float("nan"),
            active=active,
            slack=slack,
            u=tuple(u.tolist()),
            reference_done=t_act
            >= (self._plan.end_time if u_ff is not None else self.reference.end_time()),
            disturbance=tuple(z[NX:].tolist()),
            delay_steps=d,
        )
        if self._adapt_in_step:
            plant = self.plant_estimate()
            if plant is not None:
                self.apply(self.prepare(self.settings, plant))
        return u.copy()

    def _samples(self, t: float, y) -> tuple[Sample, ...]:
        """What :meth:`step` was given, as checked samples: a state (10,) becomes one
        exact sample per channel at t."""
        if isinstance(y, np.ndarray) or (
            isinstance(y, list | tuple) and len(y) and not isinstance(y[0], Sample)
        ):
            x = self._checked(y).tolist()
            return tuple(Sample(name, t, tuple(x[part])) for name, part in CHANNELS.items())
        out = []
        latest = t + self.settings.dt
        for sample in y:
            if not isinstance(sample, Sample) or sample.channel not in self._bounds:
                raise ValueError(f"not a sensor sample: {sample!r}")
            lows, highs = self._bounds[sample.channel]
            values = sample.values
            if len(values) != len(lows) or not all(map(math.isfinite, values)):
                raise ValueError(
                    f"{sample.channel} sample must be {len(lows)} finite numbers: {sample}"
                )
            if not math.isfinite(sample.t) or sample.t > latest:
                raise ValueError(f"{sample.channel} sample's time {sample.t} is not before t = {t}")
            if not all(lo <= v <= hi for lo, v, hi in zip(lows, values, highs, strict=True)):
                raise ValueError(
                    f"{sample.channel} sample {list(sample.values)} is not one this rig can "
                    f"give: a position beyond the workspace by more than its size, or a "
                    f"rate or offset beyond {MAX_RATE}"
                )
            out.append(sample)
        return tuple(out)

    def _velocity_now(self, t: float, samples) -> np.ndarray | None:
        """The end-effector velocity (3,) measured at t (None if no sample of it)."""
        for sample in samples:
            if sample.channel == "velocity" and abs(sample.t - t) < 1e-9 + 0.5 * self.settings.dt:
                return np.asarray(sample.values, dtype=float)
        return None

    def _drift_at(self, t: float) -> np.ndarray | None:
        """The plan's nonlinear drift over the period from t (10,), for the estimator
        (None where the plan has none: no plan, off its grid, not filled yet)."""
        plan = self._plan
        if plan is None or plan.drift is None or t < plan.start_time - 1e-9:
            return None
        if t >= plan.end_time:
            return plan.drift[-1]
        j = (t - plan.start_time) / self.settings.dt
        k = round(j)
        if abs(j - k) > 1e-6 or k >= min(plan.filled - 1, plan.steps):
            return None
        return plan.drift[k]

    def _plan_terms(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The MPC about the plan: (v_ff = 0 (3N,), the rows' bound shift (m,), u_ff (3,)).

        In deviation coordinates δx = x − x*, δu = u − u* about the planned trajectory
        (x*, u*) the reference is zero, so the unconstrained optimum is δv = 0 and the
        force u* − K (ξ₀ − ξ*): the plan's own force plus the LQR gain on the deviation.
        The rows bound absolute values, so they shift by their value on the plan (a
        gather from the window's stages) and by G_ξ (ξ₀ − ξ*). The plan's part ξ* of ξ₀
        goes into the step's input s, whose product with the step's maps takes it.
        """
        dt, qp = self.settings.dt, self.qp
        plan = self._plan
        if plan is None or plan.key != self._plan_key():
            plan = self._plan_ahead()
        if t >= plan.end_time:
            k = -1  # at rest: the target's equilibrium
        else:
            j = (t - plan.start_time) / dt
            k = round(j)
            if abs(j - k) > 1e-6 or k < 0:  # off the grid: this step's own window
                plan = self._plan = self._window_plan(t)
                k = 0
            elif k >= plan.steps:
                plan = self._plan_ahead(k + 1)
        self._plan_k = k
        start = plan.start(k)
        if k >= 0 and start + qp.N + 2 > plan.filled:
            self._fill(plan, start + qp.N + 2)
        tail = self._s[S_PLAN:]
        tail[:NX] = plan.states[start]
        if k < 0:
            tail[NX:] = 0.0
        else:
            tail[NX:] = plan.du[max(start - 1, 0)]
        values = plan.stages[NXI * start :].take(qp.plan_index)
        values *= qp.plan_coef
        return self._zero_v, values[:, 0] + values[:, 1], plan.du[start]

    def _plan_key(self) -> tuple[int, int]:
        """What a plan was computed for: the reference's version and the QP's generation
        (a new model, dt or QP is applied as a new QP)."""
        return (self.reference.version, self._qp_generation)

    def _plan_ahead(self, min_steps: int = 0) -> _Plan | None:
        """A new plan for the reference's move (its stages filled as the steps reach
        them): called when a move is planned or the model changes, not in the step."""
        if not self.settings.plan.payload:
            return None
        ref, dt = self.reference, self.settings.dt
        steps = max(int(np.ceil((ref.end_time() - ref.start_time) / dt)) + 2, min_steps)
        self._plan = self._new_plan(steps)
        self._plan_k = 0
        return self._plan

    def _new_plan(self, steps: int) -> _Plan:
        """A plan of ``steps`` steps with its rest stages and rest drift filled."""
        N = self.qp.N
        rest = steps + N
        rows = np.empty((steps + 2 * N + 1, NXI))
        rows[rest:, :NX] = np.r_[self.reference.target, np.zeros(NX - 3)]
        rows[rest:, NX:] = 0.0
        drift = None
        drift = np.empty((steps + 1, NX))
        drift[-1] = self._drift_of(rows[rest : rest + 2])[0]
        ref = self.reference
        return _Plan(self._plan_key(), rows, drift, steps, rest, ref.start_time, ref.end_time())

    def _fill(self, plan: _Plan, end: int) -> None:
        """Fill the plan's move stages up to ``end`` (at least PLAN_CHUNK more), and the
        drift of every step whose next stage is filled."""
        lo = plan.filled
        hi = min(plan.rest, max(end, lo + PLAN_CHUNK))
        if hi <= lo:
            return
        dt = self.settings.dt
        samples = self.reference.sample(plan.start_time + lo * dt, dt, hi - lo)
        X, U = self._flat(samples)
        plan.stage_rows[lo:hi, :NX] = X
        plan.stage_rows[lo:hi, NX:] = U - self.qp.u_op
        plan.filled = hi
        if plan.drift is not None:
            a, b = max(lo - 1, 0), min(hi - 1, plan.steps)
            if b > a:
                plan.drift[a:b] = self._drift_of(plan.stage_rows[a : b + 1])

    def _window_plan(self, t: float) -> _Plan:
        """A plan of one step whose window starts at t (off the control grid)."""
        plan = self._new_plan(1)
        X, U = self._flat(self.reference.sample(t, self.settings.dt, self.qp.N + 1))
        plan.stage_rows[: plan.rest, :NX] = X[: plan.rest]
        plan.stage_rows[: plan.rest, NX:] = U[: plan.rest] - self.qp.u_op
        plan.filled = plan.rest
        if plan.drift is not None:
            plan.drift[0] = self._drift_of(plan.stage_rows[:2])[0]
        return plan

    def _drift_of(self, rows: np.ndarray) -> np.ndarray:
        """The plan's nonlinear drift x*_{i+1} − A x*_i − B (u*_i − u_op) over stages
        ``rows`` (n, 13): (n − 1, 10)."""
        A, B = self.estimator.A[:NX, :NX], self.estimator.B[:NX]
        return rows[1:, :NX] - rows[:-1, :NX] @ A.T - rows[:-1, NX:] @ B.T

    def _checked_path(self) -> np.ndarray:
        """The planned end-effector's states (n, 10) along the reference's move every
        WORKSPACE_CHECK_S (or dt if longer), and at its end: what the workspace check
        reads (between two samples a braking end-effector passes its sampled peak by at
        most a·Δt²/8, 0.03 mm at 10 m/s²)."""
        ref = self.reference
        spacing = max(self.settings.dt, WORKSPACE_CHECK_S)
        duration = ref.end_time() - ref.start_time
        times = np.r_[
            ref.start_time + spacing * np.arange(int(duration / spacing) + 1), ref.end_time()
        ]
        return self._flat(ref.samples_at(times), held=False)[0]

    def _flat(self, s, held: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """States (n, 10) and held forces (n, 3) along n + 1 samples of the payload path
        (``held`` False: states and forces at all the samples).

        The force held over a period is the mean of the plan's at its two ends: the
        plan's force changes within a period, and holding its start value would lag
        the plan by half a period (second-order accurate instead of first).
        """
        X, U = flat_states(self.plant, s.position, s.velocity, s.acceleration, s.jerk, s.snap)
        if not held:
            return X, U
        return X[:-1], 0.5 * (U[:-1] + U[1:])

    def _feed_forward(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The exact unconstrained optimum v_ff (3N,) and its bound shift G_v v_ff (m,),
        tracking the end-effector path with the sway feed-forward s·l·a/g (plan.payload
        off). Both are constant once the reference is at rest, so they are cached then.
        """
        ref = self.reference
        at_rest = t >= ref.end_time()
        if at_rest and self._ff_cache is not None and self._ff_cache[0] == ref.version:
            return self._ff_cache[1], self._ff_cache[2]
        qp = self.qp
        samples = ref.sample(t, self.settings.dt, qp.N)
        x_ref, u_ref = self._ref_x, self._ref_u  # views into self._ref
        x_ref[:, POS] = samples.position
        x_ref[:, VEL] = samples.velocity
        np.multiply(self._sway_gain, samples.acceleration[:, :2], out=x_ref[:, SWAY])
        np.multiply(self._sway_gain, samples.jerk[:, :2], out=x_ref[:, SWAY_RATE])
        np.multiply(self.plant.total_mass, samples.acceleration[: qp.N], out=u_ref)
        v_ff = qp.FF @ self._ref
        shift_ff = qp.G_v @ v_ff
        if at_rest:
            self._ff_cache = (ref.version, v_ff, shift_ff)
        return v_ff, shift_ff

    def _active(self, z: np.ndarray, y: np.ndarray) -> tuple[tuple[str, ...], float]:
        slack = float(z[self.qp.nb :].max())
        slack = slack if slack > ACTIVE_TOL else 0.0  # ADMM leaves ~1e-10 where nothing binds
        binding = np.abs(y) > ACTIVE_TOL
        if not binding.any():
            return (), slack
        kinds = set(self.qp.row_kind[binding].tolist())
        return tuple(name for i, name in enumerate(ROW_KINDS) if i in kinds), slack

    def plan(self) -> np.ndarray:
        """The last step's predicted states over the horizon, (N+1, 10)."""
        return self.plan_later()()

    def prefill(self) -> None:
        """Fill the plan's next chunk of stages now if the coming steps would need it
        within PLAN_CHUNK steps: a loop calls it once the force it sent is on its way, so
        that the chunk (a burst of about a millisecond here) is not on the state-to-
        command path. Without it :meth:`step` fills the chunks itself when it reaches them."""
        plan = self._plan
        if plan is None or self._plan_k < 0:
            return
        need = plan.start(self._plan_k) + self.qp.N + 2 + PLAN_CHUNK
        if plan.filled < min(need, plan.rest):
            self._fill(plan, need)

    def plan_later(self) -> Callable[[], np.ndarray]:
        """:meth:`plan`, deferred: takes the last step's inputs now (a few µs) and returns
        the function that predicts the states, so that the prediction (products of the
        horizon's size, most of a ms at 1 kHz) can run off the control path."""
        if self.stats is None:
            raise RuntimeError("no step yet")
        w = np.r_[self._z, self._s[S_U], self._s[S_PLAN:]]
        xi0 = self._T_w @ w[:W_PLAN] + self._c_xi
        offset = self._steady[:NX] @ w[NX : NX + ND]
        inputs = (self._plan_v, None) if self._plan_v is not None else self._solved
        x_plan = None
        if self.settings.plan.payload:  # deviations about the plan
            start = self._plan.start(self._plan_k)
            x_plan = self._plan.states[start : start + self.qp.N + 1]
            xi0 = xi0 - w[W_PLAN:]
        return functools.partial(_predicted, self.qp, xi0, inputs, offset, x_plan)

    def _inputs(self, v_ff: np.ndarray, db: np.ndarray) -> np.ndarray:
        """The plan's pre-stabilised inputs v (3N,) from the feed-forward and the correction."""
        return _inputs(self.qp, v_ff, db)

    def _affine_maps(self) -> None:
        """The maps from w = [x̂ (10), d̂ (5), u_prev (3), ξ* (13)] used in every step.

        With the steady-state shift Δ = S d̂ (13: [Δx; Δu]), the MPC's initial state is
        ξ₀ = [x̂ − Δx; u_prev − u_op − Δu] = T w + c_ξ, and ξ* is the plan's part of it
        (zero without the plan); the rows' bounds shift by G_ξ (ξ₀ − ξ*) + C_rows Δ
        (+ the plan's or the feed-forward's part) = G_w w + c_shift; the force is
        u_op + Δu − K (ξ₀ − ξ*) + v₀ (+ the plan's) = K_w w + c_u + v₀.
        """
        qp = self.qp
        S = self.estimator.steady
        T = np.zeros((NX + NU, W_PLAN))
        T[:NX, :NX] = np.eye(NX)
        T[:, NX : NX + ND] = -S
        T[NX:, NX + ND :] = np.eye(NU)
        c_xi = np.r_[np.zeros(NX), -qp.u_op]
        from_d = np.zeros((NX + NU, W_PLAN))
        from_d[:, NX : NX + ND] = S
        self._steady = S
        self._T_w, self._c_xi = T, c_xi
        self._G_w = np.hstack([qp.G_xi @ T + qp.C_rows @ from_d, -qp.G_xi])
        self._c_shift = qp.G_xi @ c_xi
        self._K_w = np.hstack([-qp.K @ T + from_d[NX:], qp.K])
        self._c_u = qp.u_op - qp.K @ c_xi
        self._s[S_PLAN:] = 0.0  # no plan until a step reads one
        self._maps = self._step_maps()

    def _step_maps(self) -> np.ndarray:
        """The step's map (m + 3, S_SIZE) of s = [ẑ (15), u_prev (3), 1, ξ* (13)] to
        [the rows' bound shift (m); the force less v₀ and u* (3)]: G_w and K_w on
        w = [ẑ; u_prev; ξ*], with their constants on the 1."""
        w = np.zeros((W_PLAN + NXI, S_SIZE))  # w as a map of s
        w[:NZ, S_Z] = np.eye(NZ)
        w[NZ:W_PLAN, S_U] = np.eye(NU)
        w[W_PLAN:, S_PLAN:] = np.eye(NXI)
        shift = self._G_w @ w
        shift[:, S_ONE] += self._c_shift
        force = self._K_w @ w
        force[:, S_ONE] += self._c_u
        return np.vstack([shift, force])

    # -- re-tuning ----------------------------------------------------------------
    def prepare(self, settings: ControllerSettings, plant: PlantParams | None = None) -> Tuning:
        """Build everything a re-tune needs; pure and slow (a DARE, the condensed QP and
        OSQP's set-up: bench/README.md), so call it outside the control loop and hand
        the result to :meth:`apply`.

        Args:
            settings: the new settings.
            plant: a new model (e.g. :meth:`plant_estimate`'s); default: the current one.
        """
        plant = self.plant if plant is None else plant
        qp = CondensedQP(plant, settings)
        same_shape = qp.A.shape == self.qp.A.shape and qp.A.nnz == self.qp.A.nnz
        solver = None if same_shape else self._new_solver(qp, settings)
        estimator = DisturbanceEstimator(plant, settings, self.sensors)
        return Tuning(settings, qp, estimator, solver, plant)

    def apply(self, tuning: Tuning) -> None:
        """Switch to a prepared re-tune before the next step (cheap: values in place)."""
        if tuning.solver is None:
            s = osqp_settings(tuning.settings.solver, tuning.settings.dt)
            self.solver.update_values(
                tuning.qp.P.data, tuning.qp.A.data, {k: s[k] for k in UPDATABLE}
            )
        else:
            self.solver = tuning.solver
            self._solved = None
            self._zero_z = np.zeros(tuning.qp.A.shape[1])
            self._zero_db = np.zeros(tuning.qp.nb)
        self._active_last = False
        self.qp = tuning.qp
        self._buffers(tuning.qp)
        tuning.estimator.continue_from(self.estimator)  # keep what has been learnt
        self.estimator = tuning.estimator
        self._affine_maps()
        self._qp_generation += 1  # the plan terms are the QP's: recomputed below
        self._sane_bounds(tuning.settings)
        settings_changed = tuning.settings != self.settings
        self.settings = tuning.settings
        if settings_changed:  # a new model keeps the running move's shaping
            smoothing, jerk_cap = _shaping(self.plant, tuning.settings)
            self.reference.retune(
                tuning.settings.reference,
                tuning.settings.limits,
                horizontal_accel_cap(tuning.settings.limits, tuning.settings.reference, self.plant),
                smoothing,
                jerk_cap,
            )
        # the plan terms last: they read the retuned reference (a step never builds them)
        if tuning.plant is not None and tuning.plant != self.plant:
            self.plant = tuning.plant
            self._sway_gain = _sway_gain(self.plant)
            self._restart_plan_from_state()
        elif self._started:
            self._plan_ahead()

    def _restart_plan_from_state(self) -> None:
        """After a new model, bend the plan so it starts from where the payload is.

        The flat map of the new model reads the last measured state as a payload
        point, velocity, acceleration and jerk; the plan gets a smooth correction
        from that deviation to none by the move's end (reference.correct), so the
        new model's plan has no jump for the feedback to chase. After the move's end
        both models' plans are the target at rest: the payload's swing about it is the
        feedback's to damp, and a correction read from it (its acceleration, jerk and
        snap, noisy with a real sensor) would only kick the rig (the crane camera's
        re-tune at rest sent the force limit, 60 N).
        """
        if not (self.settings.plan.payload and self._started and self._x is not None):
            return
        ref = self.reference
        if self._t >= ref.end_time():
            self._plan_ahead()
            return
        now = ref.sample(self._t, self.settings.dt, 0)
        plan = np.array(
            [now.position[0], now.velocity[0], now.acceleration[0], now.jerk[0], now.snap[0]]
        )
        actual = flat_output(self.plant, self._x, self._sent[0], plan[2:, 2])
        ref.correct(self._t, actual - plan, CORRECTION_MIN_S)
        self._plan_ahead()

    def length_estimate(self) -> tuple[float, float] | None:
        """The pole length the samples show and its standard deviation, m (None before
        the fit has any, or without plan.adapt_length, a sway or a position channel)."""
        if self._length is None:
            return None
        length, std = self._length.length, self._length.std
        return None if length is None or std is None else (length, std)

    def plant_estimate(self) -> PlantParams | None:
        """The model with the pole length the samples show, once it is trusted and
        differs from the current model's; None otherwise (or with plan.adapt_length
        off). Trusted: its standard deviation is below plan.adapt_std of it; differs: by
        more than plan.adapt_threshold and by more than three standard deviations.
        :meth:`step` applies it by itself unless the controller was built with
        ``adapt_in_step=False``; then re-tune with it off the loop:
        ``ctl.apply(ctl.prepare(ctl.settings, ctl.plant_estimate()))``.

        The estimate is held within [0.5, 2]× the configured length. Fits the windows
        the samples completed since the last call (in step's own call, or off the loop).
        """
        if self._length is not None:
            self._length.fit_pending()
        estimate = self.length_estimate()
        if estimate is None:
            return None
        length, std = estimate
        plan = self.settings.plan
        if std > plan.adapt_std * length:
            return None
        length = min(max(length, 0.5 * self._prior_length), 2.0 * self._prior_length)
        change = abs(length - self.plant.l)
        if change < plan.adapt_threshold * self.plant.l or change < 3.0 * std:
            return None
        return dataclasses.replace(self.plant, l=length)

    def retune(self, settings: ControllerSettings) -> None:
        """:meth:`prepare` then :meth:`apply`, for library use between steps."""
        self.apply(self.prepare(settings))

    @staticmethod
    def _new_solver(qp: CondensedQP, settings: ControllerSettings) -> QPSolver:
        return QPSolver(qp.P, qp.q, qp.A, qp.l0, qp.u0, osqp_settings(settings.solver, settings.dt))


def _inputs(qp: CondensedQP, v_ff: np.ndarray, db: np.ndarray | None) -> np.ndarray:
    """The pre-stabilised inputs v (3N,) = v_ff + M δb (δb None: v_ff is the plan's v)."""
    return v_ff if db is None else v_ff + qp.M @ db


def _predicted(qp: CondensedQP, xi0, inputs, offset, x_plan) -> np.ndarray:
    """The states (N+1, 10) predicted from ξ₀ (13,) under v = _inputs(qp, *inputs), plus
    the steady-state offset (10,) and the plan's states (N+1, 10) or None."""
    states = qp.predict(xi0, _inputs(qp, *inputs))[:, :NX] + offset
    return states if x_plan is None else states + x_plan


def _every_period(measured: dict, dt: float) -> bool:
    """Whether the end-effector's velocity is measured at every control period, at once
    (what the delay's identification needs)."""
    velocity = measured.get("velocity")
    return (
        velocity is not None
        and velocity.latency_s == 0.0
        and (velocity.rate_hz == 0.0 or velocity.rate_hz >= 1.0 / dt - 1e-9)
    )


def _sway_gain(plant: PlantParams) -> float:
    """The end-effector reference's feed-forward sway per m/s² (plan.payload off), s²."""
    return plant.sign * plant.l / plant.g


def _shaping(plant: PlantParams, settings: ControllerSettings) -> tuple[float, float | None]:
    """The payload path's moving-average width, s, and horizontal jerk cap, m/s³
    ((0, None) without the payload plan)."""
    plan = settings.plan
    if not plan.payload:
        return 0.0, None
    if plan.smoothing_s is not None:
        return plan.smoothing_s, None
    return payload_shaping(settings.limits, settings.reference, plant, settings.dt)


def plan_start(
    plant: PlantParams, settings: ControllerSettings, x
) -> tuple[np.ndarray, np.ndarray]:
    """Where a reference restarted from the state x (10,) starts: position and velocity
    (3,) each, of the payload path's point (plan.payload) or of the end-effector."""
    x = np.asarray(x, dtype=float)
    if settings.plan.payload:
        return path_point(plant, x)
    return x[POS].copy(), x[VEL].copy()


def build_reference(plant: PlantParams, settings: ControllerSettings, position=(0.0, 0.0, 0.0)):
    """The reference a controller of these settings plans with, at rest at ``position``
    (3,) m: its limits, its caps and its smoothing (no controller needed)."""
    smoothing, jerk_cap = _shaping(plant, settings)
    return Reference(
        settings.reference,
        settings.limits,
        np.asarray(position, dtype=float),
        max_horizontal_accel=horizontal_accel_cap(settings.limits, settings.reference, plant),
        smoothing_s=smoothing,
        max_horizontal_jerk=jerk_cap,
    )


__all__ = [
    "AntiSwayController",
    "StepStats",
    "TargetError",
    "Tuning",
    "build_reference",
    "plan_start",
]
