"""The payload plan: the state and force trajectory that brings the load in still.

Each move is planned for the payload (controller/reference.py: Ruckig, then two moving
averages); the plant's flat output (the pendulum's, model/flatness.py, or the hoisting
crane's, model/hoist_flatness.py: controller/plant_models.py) turns that path into the
state and force trajectory the plant can follow with the load arriving still. The MPC
works in deviation coordinates about it: its unconstrained optimum is the plan's force
plus the DARE gain on the deviation, and its QP only adds what the constraints need.
A move's plan is filled on the control grid whole when it is built: when the move is
planned (``set_target``, a prepared move's adoption) or the model changes, never by a
step on its way (:class:`_Stages`). A move whose plant's path would break the model's
limits (the inverted pole's end-effector leads its payload out of the workspace; the
crane's rope leaves the winch's range or goes slack) is replanned gentler or refused; a
new model bends the plan so it starts from where the payload is
(:meth:`PayloadPlan.restart_from`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from controller.estimator import DisturbanceEstimator
from controller.plant_models import HoistModel, PoleModel
from controller.qp import NU, NX, NXI, CondensedQP
from controller.reference import Reference, ReferenceSamples, TargetError
from controller.settings import ControllerSettings, ReferenceLimits

#: Replans at half the acceleration before a move that breaks a limit is refused.
WORKSPACE_RETRIES = 4
#: The spacing of the samples on which a move's path is checked (the pole's end-effector
#: against the workspace, the crane's rope and forces), s (the control period if longer).
WORKSPACE_CHECK_S = 0.005
#: The shortest correction of the plan after the model changed, s.
CORRECTION_MIN_S = 0.5


class _Parts(NamedTuple):
    """What a plan is built from: the plan's generation (the QPs applied) when they were
    read, its model, settings, QP and estimator."""

    generation: int
    model: PoleModel | HoistModel
    settings: ControllerSettings
    qp: CondensedQP
    estimator: DisturbanceEstimator


@dataclass
class _Stages:
    """A move's plan on the control grid, which each step reads its terms from.

    Step k (0 ≤ k < steps; k = −1: at rest at the path's end) reads its window of
    N+1 stages from ``start(k)``; its terms cost a gather of two entries per QP row
    and a few small products (:meth:`PayloadPlan.terms`; the rest window's, the same
    at every step at rest, once per QP: :meth:`shift`). Every stage is filled when
    the plan is built (:meth:`PayloadPlan._fill`), not as the steps reach them: the
    fill's cost is mostly per call (sampling the path and its flat map for one stage
    cost ~80 % of what 64 stages cost), so a few stages per step would cost each step
    about what a chunk of 64 did every 64 steps, while the whole move at once costs
    about two such chunks (300 stages: ~1 ms here, measured on a loaded machine).

    Attributes:
        key: what it was computed for (:meth:`PayloadPlan._key`).
        stage_rows (n, 13): the stages [x*_i; u*_i − u_op], n = steps + 2N + 1: the
            move's steps + N, then N+1 at rest.
        states (n, 10), du (n, 3), stages (13n,): views of them (states, held forces
            less u_op; flattened, for the QP's plan_index).
        drift (steps + 1, 10): the plan's nonlinear drift per step (the last row: at
            rest), for the estimator.
        steps: the steps on the move's grid.
        rest: the first stage of the rest window (n − N − 1).
        start_time, end_time: the plan's first step and the reference's move's end, s.
        estimator: the estimator whose discretisation gives the drift.
        rest_shift: the QP and the rest window's bound shift (m,) under it, read-only
            (:meth:`shift`); None until a step at rest reads it.
    """

    key: tuple
    stage_rows: np.ndarray
    drift: np.ndarray
    steps: int
    rest: int
    start_time: float
    end_time: float
    estimator: DisturbanceEstimator

    states: np.ndarray = field(init=False)
    du: np.ndarray = field(init=False)
    stages: np.ndarray = field(init=False)
    rest_shift: tuple[CondensedQP, np.ndarray] | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        self.states = self.stage_rows[:, :NX]
        self.du = self.stage_rows[:, NX:]
        self.stages = self.stage_rows.reshape(-1)

    def start(self, k: int) -> int:
        """The first stage of step k's window (k = −1: the rest window)."""
        return k if k >= 0 else self.rest

    def shift(self, start: int, qp: CondensedQP) -> np.ndarray:
        """The rows' bound shift (m,) of the window from stage ``start`` under ``qp``: their
        values on the plan, a gather of two entries per row, each times its coefficient.
        The rest window's (its stages are filled once, with the plan) is taken once per
        QP and kept, read-only."""
        rest = start == self.rest
        if rest and self.rest_shift is not None and self.rest_shift[0] is qp:
            return self.rest_shift[1]
        values = self.stages[NXI * start :][qp.plan_index]  # .take's gather, in half its time
        values *= qp.plan_coef
        shift = values[:, 0] + values[:, 1]
        if rest:
            shift.flags.writeable = False
            self.rest_shift = (qp, shift)
        return shift

    def from_step(self, m: int, start_time: float, key: tuple) -> _Stages:
        """This plan from its step m (0 ≤ m < steps, at ``start_time`` s) on, for
        ``key``: views, no copy. The plan a build from that step gives, bit for bit (its
        first step's window reads no stage before it)."""
        rows, drift = self.stage_rows[m:], self.drift[m:]
        steps, rest = self.steps - m, self.rest - m
        return _Stages(key, rows, drift, steps, rest, start_time, self.end_time, self.estimator)


class PayloadPlan:
    """The MPC's plan about the payload's path (``plan.payload``).

    Args:
        model: the plant's model (controller.plant_models): its flat map, its path's
            checks and its state at rest.
        settings: the controller's settings (dt, the reference's limits, the workspace).
        reference: the payload's reference (shared with the controller).
        qp: the condensed QP (its horizon N, u_op and the rows' plan gather).
        estimator: the estimator, whose discretisation gives the plan's drift.
    """

    def __init__(
        self,
        model: PoleModel | HoistModel,
        settings: ControllerSettings,
        reference: Reference,
        qp: CondensedQP,
        estimator: DisturbanceEstimator,
    ):
        self._model = model
        self._settings = settings
        self._reference = reference
        self._qp = qp
        self._estimator = estimator
        self._zero_v = np.zeros(NU * qp.N)
        self._generation = 0  # counts QPs applied (the plan's terms depend on the QP)
        self._plan: _Stages | None = None  # the move's plan on the control grid
        self._ready: _Stages | None = None  # the next move's, built ahead (prepare_next)
        self._k = 0  # the row of the last step
        # the plan's drift holds from here on, s: a bent plan (restart_from) jumps
        # where its correction starts, which no period of the plant did
        self._drift_from = -math.inf

    # -- what the step reads ----------------------------------------------------------
    def terms(self, t: float, xi_star: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The MPC about the plan at t s: (v_ff = 0 (3N,), the rows' bound shift (m,),
        u_ff = u* (3,) N); the plan's part ξ* of the MPC's initial state goes into
        ``xi_star`` (13,).

        In deviation coordinates δx = x − x*, δu = u − u* about the planned trajectory
        (x*, u*) the reference is zero, so the unconstrained optimum is δv = 0 and the
        force u* − K (ξ₀ − ξ*): the plan's own force plus the LQR gain on the deviation.
        The rows bound absolute values, so they shift by their value on the plan (a
        gather from the window's stages) and by G_ξ (ξ₀ − ξ*) (controller/step_maps.py).
        """
        dt, qp = self._settings.dt, self._qp
        plan = self._plan
        if plan is None or plan.key != self._key():
            ready, self._ready = self._ready, None
            if ready is not None and ready.key == self._key():
                plan, self._plan = ready, ready
            else:
                plan = self.replan()
        if t >= plan.end_time:
            k = -1  # at rest: the target's equilibrium
        else:
            j = (t - plan.start_time) / dt
            k = round(j)
            if abs(j - k) > 1e-6 or k < 0:  # off the grid: this step's own window
                plan = self._plan = self._window_plan(t)
                k = 0
            elif k >= plan.steps:
                plan = self.replan(k + 1, plan.start_time)
        self._k = k
        start = plan.start(k)
        if k < 0:  # the rest stage [x*; u* − u_op = 0]
            xi_star[:] = plan.stage_rows[start]
        else:
            xi_star[:NX] = plan.states[start]
            xi_star[NX:] = plan.du[start - 1 if start > 0 else 0]
        return self._zero_v, plan.shift(start, qp), plan.du[start]

    def done(self, t: float) -> bool:
        """Whether the plan the last step read has reached its target at t s."""
        return t >= self._plan.end_time

    def drift_at(self, t: float) -> np.ndarray | None:
        """The plan's nonlinear drift over the period from t (10,), for the estimator
        (None where the plan has none: no plan, off its grid, or before the point a new
        model bent it from)."""
        plan = self._plan
        if plan is None or t < plan.start_time - 1e-9 or t < self._drift_from - 1e-9:
            return None
        if t >= plan.end_time:
            return plan.drift[-1]
        j = (t - plan.start_time) / self._settings.dt
        k = round(j)
        if abs(j - k) > 1e-6 or k >= plan.steps:
            return None
        return plan.drift[k]

    def window_states(self) -> np.ndarray:
        """The planned states (N+1, 10) of the last step's window."""
        start = self._plan.start(self._k)
        return self._plan.states[start : start + self._qp.N + 1]

    def force_changes(self, m: int) -> np.ndarray | None:
        """The plan's forces over the m periods after the last step's, less its force at
        that step (m, 3) N; None where the plan's force holds (at rest, or no plan)."""
        plan = self._plan
        if plan is None or self._k < 0:
            return None
        start = plan.start(self._k)
        du = plan.du[start : start + m + 1]
        if len(du) < m + 1:  # past the plan's last stage its force holds
            du = np.vstack([du, np.repeat(du[-1:], m + 1 - len(du), axis=0)])
        return du[1:] - du[0]

    # -- planning -------------------------------------------------------------------
    def move(
        self,
        t: float,
        target: np.ndarray,
        limits: ReferenceLimits | None,
        reference: Reference | None = None,
    ) -> float:
        """Plan a move of the reference at t s to ``target`` (3,) m; returns its duration,
        s. The plant's path along it must keep the model's limits too (the inverted pole's
        end-effector overshoots its payload by up to l·a/g when braking, and backs off as
        much when starting, and must stay in the workspace; the crane's rope must stay
        taut and in the winch's range, within the force limits). A move that breaks one is
        replanned with half the acceleration and jerk, up to WORKSPACE_RETRIES times, then
        refused (TargetError); a refusal leaves the reference as it was. The move's plan
        is built now, filled whole, for the next step to take up (as :meth:`replan`).

        ``reference``: plan on this clone of the reference instead (``Reference.clone``;
        this only reads the plan's model and settings, so it may run on another thread;
        its plan is built on that thread too, :meth:`plan_ahead`, and adopted with
        the move: :meth:`prepare_next`).
        """
        ref = self._reference if reference is None else reference
        before = ref.snapshot()
        move = limits or self._settings.reference
        for _ in range(WORKSPACE_RETRIES + 1):
            duration = ref.set_target(t, target, move)
            violation = self._path_violation(ref)
            if violation is None:
                if reference is None:  # the last step's plan stays until the next step
                    self._ready = self._grid_plan(self._parts(), ref, 0, None)
                return duration
            ref.restore(before)  # its version too: the plan it had is current again
            move = move.gentler()
        raise TargetError(
            f"{violation}; even at 1/{2**WORKSPACE_RETRIES} of the acceleration and jerk"
        )

    def replan(self, min_steps: int = 0, origin: float | None = None) -> _Stages:
        """A new plan for the reference's move, filled whole: when a move is planned or
        the model changes, not in a step's routine. ``min_steps``: at least this many
        steps; ``origin``: the plan's grid starts there, s, if before the move's start."""
        self._plan = self._grid_plan(self._parts(), self._reference, min_steps, origin)
        self._k = 0
        return self._plan

    def plan_ahead(self, reference: Reference, origin: float) -> _Stages:
        """The plan of the move just planned on ``reference`` (a clone, on the thread that
        planned it), filled whole for the steps from ``origin`` s on: the fill
        :meth:`prepare_next` would do on the control thread, done with the planning.
        It holds if nothing the plan depends on changed before it is adopted (a re-tune
        or a new model: then the adoption fills it again; a linearisation switched in,
        its drift only)."""
        return self._grid_plan(self._parts(), reference, 0, origin)

    def prepare_next(self, origin: float, ahead: _Stages | None = None) -> None:
        """Take up the plan of the move just adopted for the step at ``origin`` s, as
        one built now would be: its grid starts at ``origin`` if that is before the
        move's start (the steps until the move branches off read the path before it,
        which the reference keeps), else at the start. That is the one built ahead
        (:meth:`plan_ahead`) from there on, a view, if it still holds and reaches back
        so far; else one built now, filled whole. The last step's plan stays until the
        next step: the estimator's drift over the period before it is that plan's."""
        m, origin = -1, min(origin, self._reference.start_time)  # as a build from origin
        if ahead is not None and ahead.key[1] == self._generation:
            j = (origin - ahead.start_time) / self._settings.dt
            if abs(j - round(j)) <= 1e-6 and 0 <= round(j) < ahead.steps:
                m = round(j)
        if m >= 0:
            if ahead.estimator is not self._estimator:  # a linearisation switched in since
                _redrift(ahead, m, self._estimator)
            self._ready = ahead.from_step(m, origin, self._key())
            return
        self._ready = self._grid_plan(self._parts(), self._reference, 0, origin)

    def _parts(self) -> _Parts:
        """What a plan is built from now (its generation read first: a re-tune that
        swaps the rest meanwhile leaves a plan that does not hold)."""
        generation = self._generation
        return _Parts(generation, self._model, self._settings, self._qp, self._estimator)

    def _grid_plan(
        self, parts: _Parts, ref: Reference, min_steps: int, origin: float | None
    ) -> _Stages:
        """``ref``'s move on the control grid from its start (or ``origin`` s, if before
        it), at least ``min_steps`` steps, filled whole. A grid reaching back from the
        start by whole periods keeps the start's own times (t_start + k·dt), so the
        move's stages are bit for bit those of a plan from its start."""
        dt = parts.settings.dt
        start, first = ref.start_time, 0
        if origin is not None and origin < start:
            back = (start - origin) / dt
            first = -math.ceil(back - 1e-6)
            if abs(back - round(back)) > 1e-6:  # off the move's grid: the origin's own
                start, first = origin, 0
        steps = max(int(np.ceil((ref.end_time() - start) / dt)) + 2 - first, min_steps)
        plan = self._new_plan(parts, ref, steps, start + first * dt)
        self._fill(parts, ref, plan, start, first)
        return plan

    def retuned(
        self, settings: ControllerSettings, qp: CondensedQP, estimator: DisturbanceEstimator
    ) -> None:
        """Plan with a re-tuned QP and estimator from now on (the plan is then stale)."""
        self._settings, self._qp, self._estimator = settings, qp, estimator
        self._zero_v = np.zeros(NU * qp.N)
        self._generation += 1

    def model_changed(self, model: PoleModel | HoistModel) -> None:
        """Plan with a new model from now on (then :meth:`restart_from` the state)."""
        self._model = model

    def relinearised(
        self, model: HoistModel, qp: CondensedQP, estimator: DisturbanceEstimator
    ) -> None:
        """Go on along the same plan with the plant linearised elsewhere (the crane's rope
        rescheduled): the same flat map, settings and horizon, and a QP of the same u_op,
        so every filled stage [x*; u* − u_op] holds as it is. Only the drift, the new
        discretisation's, is recomputed, in place, from the last step's stage on (one
        small product per plan: no stage is refilled, where a :meth:`replan` refills the
        move)."""
        self._model, self._qp, self._estimator = model, qp, estimator
        for plan, first in ((self._plan, max(self._k - 1, 0)), (self._ready, 0)):
            if plan is not None:
                _redrift(plan, first, estimator)

    def restart_from(self, t: float, x: np.ndarray, u: np.ndarray) -> None:
        """After a new model, bend the plan so it starts from where the payload is: at
        t s, in the state x (10,) under the force u (3,) N last sent.

        The flat map of the new model reads that state as a payload point, velocity,
        acceleration and jerk; the plan gets a smooth correction from that deviation to
        none by the move's end (reference.correct), so the new model's plan has no jump
        for the feedback to chase. After the move's end both models' plans are the
        target at rest: the payload's swing about it is the feedback's to damp, and a
        correction read from it (its acceleration, jerk and snap, noisy with a real
        sensor) would only kick the rig (the crane camera's re-tune at rest sent the
        force limit, 60 N).
        """
        ref = self._reference
        if t >= ref.end_time():
            self.replan()
            return
        now = ref.sample(t, self._settings.dt, 0)
        plan = np.array(
            [now.position[0], now.velocity[0], now.acceleration[0], now.jerk[0], now.snap[0]]
        )
        actual = self._model.flat_output(x, u, plan[2:, 2])
        ref.correct(t, actual - plan, CORRECTION_MIN_S)
        self._drift_from = t  # the periods before t (a delay's in flight) have none
        self.replan()

    # -- the stages -----------------------------------------------------------------
    def _key(self) -> tuple[int, int]:
        """What a plan was computed for: the reference's version and the QP's generation
        (a new model, dt or QP is applied as a new QP)."""
        return (self._reference.version, self._generation)

    def _new_plan(self, parts: _Parts, ref: Reference, steps: int, start: float) -> _Stages:
        """A plan of ``ref``'s move of ``steps`` steps from ``start`` s with its rest
        stages and rest drift filled (its move's: :meth:`_fill`)."""
        N = parts.qp.N
        rest = steps + N
        rows = np.empty((steps + 2 * N + 1, NXI))
        rows[rest:, :NX] = parts.model.rest_state(ref.target)
        rows[rest:, NX:] = 0.0
        drift = np.empty((steps + 1, NX))
        drift[-1] = _drift_of(rows[rest : rest + 2], parts.estimator)[0]
        key = (ref.version, parts.generation)
        return _Stages(key, rows, drift, steps, rest, start, ref.end_time(), parts.estimator)

    def _fill(self, parts: _Parts, ref: Reference, plan: _Stages, start: float, first: int):
        """Fill the plan's move stages [0, rest) and the drift of its steps: one
        sampling of ``ref``'s path at start + k·dt, k = first, first + 1, … (rest + 1
        samples), one flat map, one product."""
        n, dt = plan.rest, parts.settings.dt
        if first < 0:
            samples = ref.samples_at(start + dt * np.arange(first, first + n + 1))
        else:
            samples = ref.sample(start, dt, n)
        X, U = _flat(parts, samples)
        plan.stage_rows[:n, :NX] = X
        plan.stage_rows[:n, NX:] = U - parts.qp.u_op
        plan.drift[:-1] = _drift_of(plan.stage_rows[: plan.steps + 1], parts.estimator)

    def _window_plan(self, t: float) -> _Stages:
        """A plan of one step whose window starts at t (off the control grid)."""
        parts, ref = self._parts(), self._reference
        plan = self._new_plan(parts, ref, 1, ref.start_time)
        X, U = _flat(parts, ref.sample(t, parts.settings.dt, parts.qp.N + 1))
        plan.stage_rows[: plan.rest, :NX] = X[: plan.rest]
        plan.stage_rows[: plan.rest, NX:] = U[: plan.rest] - parts.qp.u_op
        plan.drift[0] = _drift_of(plan.stage_rows[:2], parts.estimator)[0]
        return plan

    def _path_violation(self, ref: Reference) -> str | None:
        """The first limit the plant's path along ``ref``'s move breaks (the model's
        check), on samples every WORKSPACE_CHECK_S (or dt if longer) and at its end, in
        words; or None (between two samples a braking end-effector passes its sampled
        peak by at most a·Δt²/8, 0.03 mm at 10 m/s²)."""
        spacing = max(self._settings.dt, WORKSPACE_CHECK_S)
        duration = ref.end_time() - ref.start_time
        times = np.r_[
            ref.start_time + spacing * np.arange(int(duration / spacing) + 1), ref.end_time()
        ]
        return self._model.path_violation(ref.samples_at(times), times, self._settings)


def _flat(parts: _Parts, s: ReferenceSamples) -> tuple[np.ndarray, np.ndarray]:
    """States (n, 10) and held forces (n, 3) along n + 1 samples of the path.

    The input held over a period is the model's (``held_inputs``: the mean of the
    plan's force at the period's ends, second-order accurate where holding its start
    value would lag the plan by half a period; or the drives' speed setpoints).
    """
    X, U = parts.model.flat_states(s)
    return X[:-1], parts.model.held_inputs(X, U, parts.settings.dt)


def _drift_of(rows: np.ndarray, estimator: DisturbanceEstimator) -> np.ndarray:
    """The plan's nonlinear drift x*_{i+1} − A x*_i − B (u*_i − u_op) over stages
    ``rows`` (n, 13) under the estimator's discretisation: (n − 1, 10)."""
    A, B = estimator.A[:NX, :NX], estimator.B[:NX]
    return rows[1:, :NX] - rows[:-1, :NX] @ A.T - rows[:-1, NX:] @ B.T


def _redrift(plan: _Stages, first: int, estimator: DisturbanceEstimator) -> None:
    """The plan's drift from its step ``first`` on and at rest, under another
    discretisation (its stages hold: the same path, flat map and u_op), in place."""
    if plan.steps > first:
        plan.drift[first : plan.steps] = _drift_of(
            plan.stage_rows[first : plan.steps + 1], estimator
        )
    plan.drift[-1] = _drift_of(plan.stage_rows[plan.rest : plan.rest + 2], estimator)[0]
    plan.estimator = estimator
