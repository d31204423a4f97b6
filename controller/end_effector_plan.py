"""The end-effector plan (``plan.payload: false``): the first landing's controller.

The reference is the end-effector's own Ruckig path, and the sway it should show is
fed forward from its acceleration (s·l·a/g, the pendulum's quasi-static lean). The MPC
tracks it in absolute coordinates: its unconstrained optimum is the exact feed-forward
v_ff = FF r̄ of the condensed QP (controller/qp.py) over the horizon's reference r̄.
It has the payload plan's interface (controller/payload_plan.py), where most parts have
nothing to do: no drift for the estimator, no stages to fill (the move's path is sampled
on the control grid when it is planned), no workspace lead.
"""

from __future__ import annotations

import math

import numpy as np

from controller.estimator import DisturbanceEstimator
from controller.qp import NU, NX, CondensedQP
from controller.reference import Reference
from controller.settings import ControllerSettings, ReferenceLimits
from model import POS, SWAY, SWAY_RATE, VEL, PlantParams


class EndEffectorPlan:
    """The MPC's feed-forward along the end-effector's reference.

    Args:
        plant: the model (its pole length and mass give the sway and force feed-forward).
        settings: the controller's settings (dt).
        reference: the end-effector's reference (shared with the controller).
        qp: the condensed QP (its feed-forward map FF and the rows' G_v).
    """

    def __init__(
        self,
        plant: PlantParams,
        settings: ControllerSettings,
        reference: Reference,
        qp: CondensedQP,
    ):
        self._reference = reference
        self.model_changed(plant)
        self.retuned(settings, qp)

    def terms(self, t: float, xi_star: np.ndarray) -> tuple[np.ndarray, np.ndarray, None]:
        """The exact unconstrained optimum v_ff (3N,) at t s and its bound shift G_v v_ff
        (m,); no plan force (None), and no plan part of ξ₀ (``xi_star`` stays zero).
        Both are constant once the reference is at rest, so they are cached then."""
        ref = self._reference
        at_rest = t >= ref.end_time()
        if at_rest and self._ff_cache is not None and self._ff_cache[0] == ref.version:
            return self._ff_cache[1], self._ff_cache[2], None
        qp = self._qp
        samples = ref.sample(t, self._settings.dt, qp.N)
        x_ref, u_ref = self._ref_x, self._ref_u  # views into self._ref
        x_ref[:, POS] = samples.position
        x_ref[:, VEL] = samples.velocity
        np.multiply(self._sway_gain, samples.acceleration[:, :2], out=x_ref[:, SWAY])
        np.multiply(self._sway_gain, samples.jerk[:, :2], out=x_ref[:, SWAY_RATE])
        np.multiply(self._total_mass, samples.acceleration[: qp.N], out=u_ref)
        v_ff = qp.FF @ self._ref
        shift_ff = qp.G_v @ v_ff
        if at_rest:
            self._ff_cache = (ref.version, v_ff, shift_ff)
        return v_ff, shift_ff, None

    def done(self, t: float) -> bool:
        """Whether the reference has reached its target at t s."""
        return t >= self._reference.end_time()

    def drift_at(self, t: float) -> None:
        """No drift: the end-effector's reference is no trajectory of the plant."""
        return None

    def window_states(self) -> None:
        """No planned states: the predictions are absolute."""
        return None

    def move(
        self,
        t: float,
        target: np.ndarray,
        limits: ReferenceLimits | None,
        reference: Reference | None = None,
    ) -> float:
        """Plan the reference's move (or its clone ``reference``'s) at t s to ``target``
        (3,) m; its duration, s. The controller's own reference samples the move's
        control grid now, whole (the steps' windows are then slices of it: no step
        samples a chunk of the path on its way; a clone's: :meth:`plan_ahead`)."""
        if reference is not None:
            return reference.set_target(t, target, limits)
        duration = self._reference.set_target(t, target, limits)
        self.plan_ahead(self._reference, t)
        return duration

    def replan(self) -> None:
        """Nothing to replan: the reference is the plan."""

    def plan_ahead(self, reference: Reference, origin: float) -> None:
        """Sample the move just planned on ``reference`` on the control grid, whole (the
        controller's own, or a clone: it hands its samples over when it is adopted,
        ``Reference.adopt``). Nothing else to build (``origin`` s: the steps before the
        move's start read the path before it)."""
        dt = self._settings.dt
        reference.sample(
            reference.start_time, dt, math.ceil(reference.duration() / dt) + self._qp.N
        )

    def prepare_next(self, origin: float, ahead: None = None) -> None:
        """Nothing to prepare: the reference is the plan."""

    def retuned(
        self,
        settings: ControllerSettings,
        qp: CondensedQP,
        estimator: DisturbanceEstimator | None = None,
    ) -> None:
        """Track with a re-tuned QP from now on: the reference vector r̄ =
        [x_ref (N+1, 10), u_ref (N, 3)] is the QP's size."""
        self._settings, self._qp = settings, qp
        self._ref = np.zeros(qp.n_ref)
        self._ref_x = self._ref[: NX * (qp.N + 1)].reshape(qp.N + 1, NX)
        self._ref_u = self._ref[NX * (qp.N + 1) :].reshape(qp.N, NU)
        self._ff_cache: tuple | None = None

    def model_changed(self, plant: PlantParams) -> None:
        """Feed forward the sway and force of a new model from now on."""
        self._sway_gain = plant.sign * plant.l / plant.g  # the sway per m/s², s²
        self._total_mass = plant.total_mass

    def restart_from(self, t: float, x: np.ndarray, u: np.ndarray) -> None:
        """Nothing to bend: the end-effector's reference does not depend on the model."""
