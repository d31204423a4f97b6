"""The anti-sway MPC: a planned path in, force out, with fallbacks and stats.

:class:`AntiSwayController` composes the parts, each in a module of its own:

* the plan the MPC works about (controller/planning.py): the payload's, whose flat map
  gives the state and force trajectory that brings the load in still
  (controller/payload_plan.py), or the end-effector's with a feed-forward sway
  (controller/end_effector_plan.py, ``plan.payload: false``);
* the state estimate (controller/estimator.py) at the time the force acts, over the
  command delay (controller/command_delay.py);
* the feedback: one product of precomposed maps gives each step its constraints'
  bound shift and its force (controller/step_maps.py, on the QP of controller/qp.py);
* the constraints' correction and its fallbacks (controller/correction.py): when no
  constraint can bind, OSQP is not called at all;
* the pole length's estimate, which offers a new model (controller/length_model.py);
  applying it, or any re-tune (:meth:`AntiSwayController.prepare`,
  :meth:`AntiSwayController.apply`), rebuilds the QP and the maps off the loop and
  bends the plan to start from where the payload is;
* the hoisting crane's schedule of linearisations on its rope's length
  (controller/schedule.py): each planned move prepares those its path passes through, so the
  step's switch to the rope's next length builds nothing.

What the controller is given is checked first (controller/measurement.py).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from controller.command_delay import CommandDelay
from controller.correction import Correction, inputs, new_solver
from controller.estimator import DisturbanceEstimator
from controller.laws import ControlLaw
from controller.length_model import LengthModel
from controller.measurement import MeasurementCheck
from controller.planning import (
    PreparedMove,
    build_reference,
    new_plan,
    plan_start,
    retune_reference,
)
from controller.plant_models import (
    AnyPlant,
    HoistModel,
    PoleModel,
    SpeedLoop,
    plant_model,
)
from controller.qp import NU, NX, CondensedQP, condensed_qp
from controller.reference import TargetError
from controller.schedule import Linearisation, Schedule
from controller.settings import ControllerSettings, ReferenceLimits
from controller.solver import QPSolver
from controller.step_maps import S_PLAN, S_U, S_Z, StepMaps, step_input
from model import VEL, PlantParams
from model.hoist import HoistParams
from model.sensors import Sensors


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
class Tuning:
    """A re-tune prepared off the control loop (see :meth:`AntiSwayController.prepare`)."""

    settings: ControllerSettings
    qp: CondensedQP
    estimator: DisturbanceEstimator | None
    solver: QPSolver | None = field(default=None)  # a new solver when the QP's shape changed
    model: PoleModel | HoistModel | None = field(default=None)  # the model it was built for
    #: The same plant and settings linearised elsewhere, prepared (the crane's rope
    #: rescheduled): :meth:`AntiSwayController.apply` swaps it in.
    prepared: Linearisation | None = field(default=None)


class AntiSwayController:
    """MPC that moves the end-effector along a Ruckig reference while damping the sway.

    Args:
        plant: the plant as the controller believes it: the pendulum on the end-effector
            (:class:`model.PlantParams`), the hoisting crane (:class:`model.hoist.HoistParams`,
            its target the load's position with the trolley at height 0) or either's
            model (controller.plant_models).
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
        plant: AnyPlant,
        settings: ControllerSettings,
        sensors: Sensors | None = None,
        *,
        adapt_in_step: bool = True,
    ):
        self.model = plant_model(plant, settings.drive)
        self.plant: PlantParams | HoistParams = self.model.params
        self.settings = settings
        self._speed_loop = SpeedLoop.of(settings.drive, settings.dt)  # None: forces
        self.sensors = sensors or Sensors()
        self.qp = condensed_qp(self.model, settings)
        self.estimator = DisturbanceEstimator(self.model, settings, self.sensors)
        self.reference = build_reference(self.model, settings)
        measured = self.sensors.measured()
        #: The solver the controller set up or took last: a drop-in set in its place
        #: (:attr:`solver`) keeps its own, its values rewritten at a switch.
        self._own_solver = new_solver(self.qp, settings)
        self._correction = Correction(self.qp, self._own_solver)
        self._schedule = Schedule(self.plant, settings, self.sensors)
        self._lin: Linearisation | None = None  # the prepared one stepping now, if any
        self._length = (
            LengthModel.for_rig(self.plant, settings, measured, not adapt_in_step)
            if self.model.adapts_length
            else None
        )
        self._adapt_in_step = adapt_in_step
        self._delay = CommandDelay(
            settings, measured, *self.estimator.plant_matrices(), self.qp.u_op
        )
        #: Whether the forces this controller returns act on the rig (False: a hot standby's
        #: do not, so they say nothing of the delay; its measurement pauses).
        self.forces_act = True
        self._plan = new_plan(self.model, settings, self.reference, self.qp, self.estimator)
        self._x: np.ndarray | None = None  # the estimate the last step acted on
        #: Why the target given before the first step was refused there (None: it was not).
        self.target_error: str | None = None
        self._started = False
        self._pending: tuple[np.ndarray, ReferenceLimits | None] | None = None
        self._t = 0.0
        self._s = step_input()  # the last step's input (its ẑ: at the time its force acts)
        self._maps = StepMaps(self.qp, self.estimator.steady)
        self._check = MeasurementCheck(settings, self.model)
        self._last: tuple | None = None  # the last step's outcome, for stats
        self._stats: StepStats | None = None

    @property
    def stats(self) -> StepStats | None:
        """What the last step did (None before the first step)."""
        if self._stats is None and self._last is not None:
            t, law, solved, active, slack, u, done, values, d = self._last
            status, iterations, solve_time_us, cost = solved or ("solved", 0, 0.0, 0.0)
            self._stats = StepStats(
                t=t,
                law=law,
                status=status,
                iterations=iterations,
                solve_time_us=solve_time_us,
                cost=cost,
                active=active,
                slack=slack,
                u=tuple(u),
                reference_done=done,
                disturbance=tuple(values[NX:]),
                delay_steps=d,
            )
        return self._stats

    def last_solve(self) -> tuple[ControlLaw, int, float]:
        """The last step's law, OSQP iterations and OSQP's run time, µs (what a command
        reports): :attr:`stats`'s, without making them."""
        law, solved = self._last[1], self._last[2]
        return (law, 0, 0.0) if solved is None else (law, solved[1], solved[2])

    @property
    def solver(self) -> QPSolver:
        """The QP solver the step calls (replaceable by a drop-in with its methods)."""
        return self._correction.solver

    @solver.setter
    def solver(self, solver: QPSolver) -> None:
        self._correction.solver = solver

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
            TargetError: outside the workspace, malformed, or not plannable (with the
                payload plan: its end-effector's path would leave the workspace).
        """
        target = self._checked_target(position)
        if not self._started:
            self._pending = (target, limits)
            return None
        return self._move(self._t if t is None else t, target, limits)

    def _move(self, t: float, target: np.ndarray, limits: ReferenceLimits | None) -> float:
        """Plan the move at t s (its duration, s), with the linearisations its path passes
        through (:class:`controller.schedule.Schedule`)."""
        duration = self._plan.move(t, target, limits)
        self._schedule.prepare_along(self.model, self.reference)
        return duration

    def prepare_target(
        self, position, limits: ReferenceLimits | None = None, t: float | None = None
    ) -> PreparedMove:
        """A move to ``position`` (3,) m to plan off the control path: this checks the
        target and clones the reference (tens of µs); the move's :meth:`PreparedMove.plan`
        (the cost of :meth:`set_target`, with the linearisations its path passes through)
        may then run on another thread, and
        :meth:`set_prepared_target` adopts it between two steps. ``t``: when it branches
        off the current path, s (default: the last step's time; a time still ahead when
        it is adopted makes the hand-over exact).

        Raises:
            TargetError: outside the workspace or malformed.
        """
        target = self._checked_target(position)
        when = self._t if t is None else t
        along = functools.partial(self._schedule.prepare_along, self.model)
        origin = self._t + self.settings.dt
        clone = self.reference.clone()
        return PreparedMove(self._plan, clone, target, limits, when, origin, along)

    def set_prepared_target(self, move: PreparedMove) -> float | None:
        """Adopt a planned :class:`PreparedMove` (cheap); one made stale since (a move,
        restart, re-tune or new model came between, or it was never planned) is planned
        here instead, as :meth:`set_target` would. Returns and raises as set_target."""
        fresh = self._started and move.planner is self._plan
        if fresh and move.error is not None and self.reference.unchanged_since(move.reference):
            raise move.error
        if fresh and move.duration is not None and self.reference.adopt(move.reference):
            self._plan.prepare_next(self._t + self.settings.dt, move.ahead)  # not in the step
            return move.duration
        return self.set_target(move.target, move.limits, move.t)

    def reset(self, t: float, y) -> None:
        """Restart the reference from what the sensors show (samples, or a state (10,)),
        e.g. after a watchdog fault: the estimator starts again from these samples (the
        last estimate where they say nothing).

        Raises:
            ValueError: y is not a measurement of a state this rig can be in (see
                :meth:`step`).
        """
        samples = self._check.samples(t, y)
        est = self.estimator
        base = est.state if est.state is not None else np.zeros(NX)
        est.reset(self._check.state(est.initial_state(samples, base)))
        est.update(t, samples, self.qp.u_op)
        x = est.state
        self.reference.reset(t, *plan_start(self.model, self.settings, x))
        if self._length is not None:  # a first step starts still, as its filter does
            self._length.reset(at_rest=not self._started)
        self._plan.replan()
        self._delay.restart(self.qp.u_op)  # the last forces are stale after a gap
        self._correction.forget()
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
        return self._delay.steps

    @property
    def link_delay_steps(self) -> int:
        """The part of it that is the link's (:meth:`set_delay_floor`), control periods: a
        command takes that long to reach the rig, which applies it from then (the
        drives' own dead time, the rest, follows there)."""
        return self._delay.floor

    def set_delay(self, steps: int) -> None:
        """Compensate a command delay of ``steps`` control periods (told, e.g. the link's);
        with ``delay.identify`` the measured one replaces it when the data disagree."""
        self._delay.set_steps(steps)

    def set_delay_floor(self, steps: int) -> None:
        """Compensate at least ``steps`` control periods from now on: the
        link's own delay, measured from its round trips (a loop's node does it from the
        sim's status), whatever the response shows."""
        self._delay.set_floor(steps)

    def force_applied(self, u) -> None:
        """The force (3,) N the rig held in place of the one the last step returned (a
        hot standby's: the active controller's), for the estimator's next prediction."""
        self._delay.sent[0] = np.array(u, dtype=float)

    def _checked_target(self, position) -> np.ndarray:
        """``position`` as a (3,) array, checked by the reference (in the workspace) and
        the model (the crane's rope at rest in the winch's range); else TargetError."""
        target = self.reference.check_target(position)
        self.model.check_target(target, self.settings.limits)
        return target

    # -- the step -----------------------------------------------------------------
    def step(self, t: float, y) -> np.ndarray:
        """The force (3,) N to send at time t s, for what the sensors delivered since the
        last step: a sequence of :class:`model.sensors.Sample` (each stamped with its
        measurement time), or a whole measured state (10,) (all channels, exact, now).

        Raises:
            ValueError: a malformed sample or state, or one this rig cannot be in.
        """
        samples = self._check.samples(t, y)
        qp = self.qp
        if not self._started:
            self.reset(t, samples)
            samples = ()
            if self._pending is not None:
                try:
                    self._move(t, *self._pending)
                except TargetError as exc:  # known only now, from the measured start
                    self.target_error = str(exc)
                self._pending = None
        dt = self.settings.dt
        est, plan, delay = self.estimator, self._plan, self._delay
        delay.advance(t, dt)
        d_before = delay.steps
        z = est.update(t, samples, delay.sent[d_before], plan.drift_at(t - dt))
        d = delay.update(t, dt, samples, z[:NX], self.forces_act)
        if d != d_before:  # the filter was given the forces of another delay: again
            z = est.reinput(lambda t_i: delay.acting(t_i, dt))
        if self._length is not None:
            self._length.update(samples, est.sway_jumps)
        if d:  # the state when this force acts: the forces sent meanwhile act first
            drifts = [plan.drift_at(t + i * dt) for i in range(d)]
            z = est.predict_ahead(delay.in_flight(), drifts)
        t_act = t + d * dt
        values = z.tolist()  # the estimate's floats, for its check and the stats
        if not self._check.holds(values[:NX]):
            self._check.state(z[:NX])  # refused: no state of this rig (raises)
        self._x = z[:NX].copy()
        self._t = t_act
        # One product gives the rows' bound shift and the force: both are affine in
        # s = [ẑ (15), u_prev (3), 1, ξ* (13)] (controller/step_maps.py).
        s = self._s
        s[S_Z] = z
        s[S_U] = delay.sent[0]
        v_ff, shift_ff, u_ff = plan.terms(t_act, s[S_PLAN:])
        out = self._maps.matrix.dot(s)  # as @, without the matmul ufunc's dispatch (1 µs)
        m = qp.l0.shape[0]
        shift = out[:m]
        shift += shift_ff
        first, law, result, active, slack = self._correction.first_input(
            qp.l0 - shift, qp.u0 - shift, v_ff
        )
        u = out[m:]
        u += first
        if u_ff is not None:
            u += u_ff
        if self._speed_loop is None:
            np.minimum(np.maximum(u, qp.force_min, out=u), qp.force_max, out=u)
        else:  # speed setpoints the drive's loop follows as modelled, within the limits
            self._speed_loop.bound(u, z[VEL], qp.force_min, qp.force_max)
        delay.sent.appendleft(u.copy())
        # what the step did, for stats (made when read: a dataclass of 12 fields costs
        # 3 µs of the step; OSQP's numbers are read now, as it may be called again)
        solved = None
        if result is not None:
            cost = result.objective if law == "mpc" else float("nan")
            solved = (result.status, result.iterations, result.run_time * 1e6, cost)
        self._last = (t, law, solved, active, slack, u.tolist(), plan.done(t_act), values, d)
        self._stats = None
        if self._adapt_in_step:
            self.adapt()
        return u.copy()

    def adapt(self) -> None:
        """Re-tune with the model :meth:`plant_estimate` offers, if any: what :meth:`step`
        does by itself unless the controller was built with ``adapt_in_step=False``; then
        a loop calls it between two steps (the fit and the re-tune off the step)."""
        plant = self.plant_estimate()
        if plant is not None:
            self.apply(self.prepare(self.settings, plant))

    def forces_ahead(self, m: int) -> np.ndarray:
        """The forces (m, 3) N the last step plans for the m periods after its own
        (m < N), within the force limits (speed setpoints: also within the drive loop's
        reach of the speeds the lag gives, as the step's own): what a rig plays when no
        fresh command reaches it in time (a late or lost one) instead of holding the last
        force; the next step takes them as the forces that acted over the periods the loop
        did not answer (its own command carries them: ``Command.ahead``). Each is the
        step's force plus the predicted change of the stage input, w_i − w_0, and of the
        payload plan's force: a few small products (the horizon's first m + 1 stages)."""
        if self.stats is None:
            raise RuntimeError("no step yet")
        s, qp = self._s, self.qp
        if not 0 <= m < qp.N:
            raise ValueError(f"forces ahead: m must be in [0, N = {qp.N}) (got {m})")
        from_s, from_v = self._maps.ahead_maps(m)  # ξ₀ − ξ* composed in: one product
        v_ff, db = self._correction.last_inputs()
        head = slice(0, NU * (m + 1))
        # ndarray.dot: the same product as @, without the matmul ufunc's dispatch (1 µs)
        v_head = v_ff[head] if db is None else v_ff[head] + qp.M[head].dot(db)
        changes = from_s.dot(s)
        changes += from_v.dot(v_head)
        forces = changes.reshape(m, NU)
        forces += self._delay.sent[0]
        plan_changes = self._plan.force_changes(m)
        if plan_changes is not None:
            forces += plan_changes
        loop = self._speed_loop
        if loop is None:
            forces.clip(qp.force_min, qp.force_max, out=forces)  # one call: max, then min
        else:  # as the step's own, from the speeds the lag gives after it
            loop.bound_ahead(forces, self._delay.sent[0], self._x[VEL], qp.force_min, qp.force_max)
        self._delay.ahead = forces.copy() if m else None  # what the rig plays if no step
        return forces

    def plan(self) -> np.ndarray:
        """The last step's predicted states over the horizon, (N+1, 10)."""
        return self.plan_later()()

    def plan_later(self) -> Callable[[], np.ndarray]:
        """:meth:`plan`, deferred: takes the last step's inputs now (a few µs) and returns
        the function that predicts the states, so that the prediction (products of the
        horizon's size, most of a ms at 1 kHz) can run off the control path."""
        if self.stats is None:
            raise RuntimeError("no step yet")
        xi0, offset = self._maps.initial_state(self._s)
        x_plan = self._plan.window_states()
        if x_plan is not None:  # deviations about the plan
            xi0 = xi0 - self._s[S_PLAN:]
        inputs_v = self._correction.last_inputs()
        return functools.partial(_predicted, self.qp, xi0, inputs_v, offset, x_plan)

    # -- re-tuning ----------------------------------------------------------------
    def prepare(self, settings: ControllerSettings, plant: AnyPlant | None = None) -> Tuning:
        """Build everything a re-tune needs; pure and slow (a DARE, the condensed QP and
        OSQP's set-up: bench/README.md), so call it outside the control loop and hand
        the result to :meth:`apply`. The same plant and settings linearised elsewhere
        (the crane's rope rescheduled) take the :class:`Schedule`'s linearisation,
        prepared when the move was planned (tens of µs; built here if it was not).

        Args:
            settings: the new settings.
            plant: a new model (e.g. :meth:`plant_estimate`'s); default: the current one.
        """
        model = plant_model(self.model if plant is None else plant, settings.drive)
        if model != self.model and self._schedule.serves(model.params, settings):
            lin = self._schedule.get(model)
            estimator = DisturbanceEstimator(model, settings, self.sensors)
            return Tuning(settings, lin.qp, estimator, None, model, lin)
        qp = condensed_qp(model, settings)
        same_shape = qp.A.shape == self.qp.A.shape and qp.A.nnz == self.qp.A.nnz
        solver = None if same_shape else new_solver(qp, settings)
        estimator = DisturbanceEstimator(model, settings, self.sensors)
        return Tuning(settings, qp, estimator, solver, model)

    def apply(self, tuning: Tuning) -> None:
        """Switch to a prepared re-tune before the next step (cheap: values in place; a
        prepared linearisation of the same plant and settings, tens of µs: :meth:`_switch`)."""
        if tuning.prepared is not None and self._schedule.serves(
            tuning.model.params, tuning.settings
        ):
            self._switch(tuning)
            return
        self._correction.retuned(tuning.qp, tuning.solver, tuning.settings)
        if tuning.solver is not None:
            self._own_solver = tuning.solver
        self.qp = tuning.qp
        # keep what has been learnt, but for the disturbance under another model: it
        # held that model's error (a pole 30 % long, learnt over the first 0.2 s, pulled
        # the inverted pole's payload 33 mm off the plan after the switch; 5 mm without)
        model_changed = tuning.model is not None and tuning.model != self.model
        # the same plant linearised elsewhere (the crane's rope) keeps its disturbance
        same_plant = not model_changed or tuning.model.params == self.plant
        tuning.estimator.continue_from(self.estimator, disturbance=same_plant)
        self.estimator = tuning.estimator
        self._maps = StepMaps(self.qp, self.estimator.steady)
        self._s[S_PLAN:] = 0.0  # no plan until a step reads one
        self._check = MeasurementCheck(tuning.settings, tuning.model or self.model)
        settings_changed = tuning.settings != self.settings
        payload_changed = tuning.settings.plan.payload != self.settings.plan.payload
        self.settings = tuning.settings
        self._speed_loop = SpeedLoop.of(self.settings.drive, self.settings.dt)
        if settings_changed:  # a new model keeps the running move's shaping
            retune_reference(self.reference, self.model, self.settings)
        if payload_changed:
            self._plan = new_plan(
                self.model, self.settings, self.reference, self.qp, self.estimator
            )
        else:  # the plan's terms are the QP's: it replans below
            self._plan.retuned(self.settings, self.qp, self.estimator)
        # the plan last: it reads the retuned reference (a step never builds it)
        if model_changed:
            self.model = tuning.model
            self.plant = self.model.params
            self._plan.model_changed(self.model)
        if self._started and not same_plant:
            self._plan.restart_from(self._t, self._x, self._delay.sent[0])
        elif self._started:  # the same path and flat map: only the plan's terms are new
            self._plan.replan()
        if not self._schedule.serves(self.plant, self.settings):
            self._schedule = Schedule(self.plant, self.settings, self.sensors)
            self._lin = None  # the solver now holds this re-tune's QP, no linearisation's

    def _switch(self, tuning: Tuning) -> None:
        """:meth:`apply` of a prepared linearisation of the same plant and settings (the
        crane's rope rescheduled): its QP, OSQP (set up for it: nothing is refactored),
        maps and check swap in; the filter goes on with its disturbance (the same plant);
        the plan keeps its stages (``relinearised``: same path, flat map and u_op), so
        :meth:`plan` and :meth:`forces_ahead` right after it read the same window."""
        lin = tuning.prepared
        if self._correction.solver is self._own_solver:
            if self._lin is not None:
                self._lin.solver = self._own_solver  # given back to the one it left
            solver, lin.solver = lin.solver, None
            # a re-tune's first solve starts from zero (Correction.retuned), so does this
            solver.warm_start(x=np.zeros(lin.qp.A.shape[1]), y=lin.qp.y_rest)
            self._correction.solver = self._own_solver = solver
            self._correction.qp = lin.qp
            self._lin = lin
        else:  # a drop-in in its place: its values rewritten, as a re-tune's
            self._correction.retuned(lin.qp, None, tuning.settings)
        self.qp = lin.qp
        tuning.estimator.continue_from(self.estimator)
        self.estimator = tuning.estimator
        self._maps = lin.maps  # the last step's plan part ξ* (in self._s) holds: same plan
        self._check = lin.check
        self.model = lin.model
        self._plan.relinearised(lin.model, lin.qp, self.estimator)

    def length_estimate(self) -> tuple[float, float] | None:
        """The pole length the samples show and its standard deviation, m (None before
        the fit has any, or without plan.adapt_length, a sway or a position channel)."""
        return None if self._length is None else self._length.estimate()

    def plant_estimate(self) -> PlantParams | HoistModel | None:
        """The model to switch to, if any: the pendulum's with the pole length the
        samples show, or the hoisting crane's linearised on the rope's present length
        (:meth:`controller.plant_models.HoistModel.rescheduled`); None otherwise.
        :meth:`step` applies it by itself unless the controller was built with
        ``adapt_in_step=False``; then re-tune with it off the loop (:meth:`adapt`).

        The pole's length: once its estimate is trusted and differs from the current
        model's; None otherwise (or with plan.adapt_length off). Trusted: its standard
        deviation is below plan.adapt_std of it; differs: by more than three standard
        deviations and by more than plan.adapt_threshold (or by less, once the estimate
        is three times surer than the one the model in use came from, and then, with the
        plan at rest, by one standard deviation:
        :meth:`controller.length_model.LengthModel.offer`). The estimate is held within
        [0.5, 2]× the configured length. Fits the windows the samples completed since
        the last call (in step's own call, or off the loop).
        """
        if self._length is not None:
            at_rest = self._started and self._plan.done(self._t)
            return self._length.offer(self.plant, self.settings.plan, at_rest)
        return None if self._x is None else self.model.rescheduled(self._x)

    def retune(self, settings: ControllerSettings) -> None:
        """:meth:`prepare` then :meth:`apply`, for library use between steps."""
        self.apply(self.prepare(settings))


def _predicted(qp: CondensedQP, xi0, inputs_v, offset, x_plan) -> np.ndarray:
    """The states (N+1, 10) predicted from ξ₀ (13,) under v = inputs(qp, *inputs_v), plus
    the steady-state offset (10,) and the plan's states (N+1, 10) or None."""
    states = qp.predict(xi0, inputs(qp, *inputs_v))[:, :NX] + offset
    return states if x_plan is None else states + x_plan


__all__ = ["AntiSwayController", "StepStats", "Tuning"]
