"""The reference a controller plans with, and the plan its MPC follows.

``plan.payload`` (the default) plans the payload's path and follows the state and
force trajectory the flat map gives (:class:`controller.payload_plan.PayloadPlan`);
``plan.payload: false`` plans the end-effector's path and feeds the sway forward
(:class:`controller.end_effector_plan.EndEffectorPlan`). Both offer the step the same
methods: ``terms`` (its feed-forward, its bounds' shift and its plan force), ``done``,
``drift_at``, ``window_states``, ``move``, ``replan``, ``prepare_next``,
``retuned``, ``model_changed`` and ``restart_from`` (and the payload plan
``relinearised``, for the crane's schedule of linearisations: controller.schedule.Schedule).
The reference's shaping (its moving averages and horizontal caps) follows from the same
settings and model, here only.

A move can be planned off the control path (:class:`PreparedMove`): on a clone of the
reference, on another thread, then adopted between two steps; the same thread prepares
what else the planned path needs (the crane's linearisations along it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controller.end_effector_plan import EndEffectorPlan
from controller.estimator import DisturbanceEstimator
from controller.payload_plan import PayloadPlan
from controller.plant_models import AnyPlant, PoleModel, plant_model
from controller.qp import CondensedQP
from controller.reference import Reference, TargetError
from controller.settings import ControllerSettings, ReferenceLimits
from model import POS, VEL, SettingsError


def new_plan(
    plant: AnyPlant,
    settings: ControllerSettings,
    reference: Reference,
    qp: CondensedQP,
    estimator: DisturbanceEstimator,
) -> PayloadPlan | EndEffectorPlan:
    """The plan these settings follow, along ``reference`` (not yet planned: see its
    ``replan``).

    Raises:
        SettingsError: ``plan.payload: false`` for a plant planned only about its load
            (the hoisting crane).
    """
    model = plant_model(plant)
    if settings.plan.payload:
        return PayloadPlan(model, settings, reference, qp, estimator)
    if not isinstance(model, PoleModel):
        raise SettingsError("plan.payload", False, "the hoisting crane plans its load's path")
    return EndEffectorPlan(model.params, settings, reference, qp)


@dataclass
class PreparedMove:
    """A move planned on a clone of the reference, to be adopted between two steps
    (``AntiSwayController.prepare_target`` makes it, :meth:`plan` plans it on any
    thread, ``AntiSwayController.set_prepared_target`` adopts it).

    Attributes:
        planner: the plan it was made for (a re-tune's new plan makes it stale).
        reference: the clone it is planned on.
        target: where it goes, (3,) m (checked).
        limits: its per-move limits (None: the configured ones).
        t: the time it branches off the current path, s.
        origin: the first step that may adopt it, s (the one after the last step when it
            was made): its plan is built from there on.
        along: what to prepare along the planned path, given the clone once the move is
            planned (the controller's linearisations the path passes through), or None.
        duration: the move's duration, s, once planned (None before, or if refused).
        error: why the plan refused it (None: it did not).
        ahead: the plan's stages built with it (the payload plan's; None before, or for
            the end-effector plan, whose clone keeps its sampled path instead).
    """

    planner: PayloadPlan | EndEffectorPlan
    reference: Reference
    target: np.ndarray
    limits: ReferenceLimits | None
    t: float
    origin: float
    along: Callable[[Reference], None] | None = None
    duration: float | None = None
    error: TargetError | ValueError | None = None
    ahead: object | None = None

    def plan(self) -> None:
        """Plan the move on the clone, fill its plan, then prepare what its path needs
        (``along``): the cost of a set_target, touching nothing the control thread reads
        until it is whole."""
        try:
            self.duration = self.planner.move(self.t, self.target, self.limits, self.reference)
        except (TargetError, ValueError) as exc:  # what set_target raises, refused the same
            self.error = exc
            return
        self.ahead = self.planner.plan_ahead(self.reference, self.origin)
        if self.along is not None:
            self.along(self.reference)


def build_reference(plant: AnyPlant, settings: ControllerSettings, position=(0.0, 0.0, 0.0)):
    """The reference a controller of these settings plans with, at rest at ``position``
    (3,) m: its limits, its caps and its smoothing (no controller needed)."""
    model = plant_model(plant)
    smoothing, jerk_cap = model.shaping(settings)
    return Reference(
        settings.reference,
        settings.limits,
        np.asarray(position, dtype=float),
        max_horizontal_accel=model.accel_cap(settings),
        smoothing_s=smoothing,
        max_horizontal_jerk=jerk_cap,
    )


def retune_reference(reference: Reference, plant: AnyPlant, settings: ControllerSettings):
    """Give ``reference`` the limits, caps and smoothing of new settings: the limits and
    caps for the next target, a new smoothing at once (``Reference.retune``)."""
    model = plant_model(plant)
    smoothing, jerk_cap = model.shaping(settings)
    reference.retune(
        settings.reference, settings.limits, model.accel_cap(settings), smoothing, jerk_cap
    )


def plan_start(plant: AnyPlant, settings: ControllerSettings, x) -> tuple[np.ndarray, np.ndarray]:
    """Where a reference restarted from the state x (10,) starts: position and velocity
    (3,) each, of the payload path's point (plan.payload) or of the end-effector."""
    x = np.asarray(x, dtype=float)
    if settings.plan.payload:
        return plant_model(plant).path_point(x)
    return x[POS].copy(), x[VEL].copy()
