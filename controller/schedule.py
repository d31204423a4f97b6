"""The hoisting crane's schedule of linearisations on its rope's length, prepared off the
control path: each planned move builds those its path passes through (its QP, OSQP set
up for it, the step's maps, the measurement check), so the step's switch to the rope's
next grid length (controller/plant_models.py: ``HoistModel.rescheduled``) builds nothing
(:meth:`controller.mpc.AntiSwayController.apply`). The fixed pole has none.
"""

from __future__ import annotations

from dataclasses import dataclass

from controller.correction import new_solver
from controller.estimator import DisturbanceEstimator
from controller.measurement import MeasurementCheck
from controller.plant_models import HoistModel, PoleModel
from controller.qp import CondensedQP, condensed_qp
from controller.reference import Reference
from controller.settings import ControllerSettings
from controller.solver import QPSolver
from controller.step_maps import StepMaps
from model import PlantParams
from model.hoist import HoistParams
from model.sensors import Sensors


@dataclass(eq=False)
class Linearisation:
    """One linearisation of the plant for a controller's settings and sensors, built off
    the control path so that a switch to it builds nothing (:meth:`AntiSwayController.apply`).

    Attributes:
        model: the model (the hoisting crane's, at a grid length of its rope).
        qp: its condensed QP.
        maps: its step's maps (the QP's, with its filter's steady-state shift).
        check: its measurement check.
        solver: OSQP set up for ``qp``; None while the controller steps with it (the
            switch to it takes it, the switch away gives it back).
    """

    model: HoistModel
    qp: CondensedQP
    maps: StepMaps
    check: MeasurementCheck
    solver: QPSolver | None


class Schedule:
    """The linearisations prepared for one plant, settings and sensors, by model: the
    models of that plant linearised elsewhere (the crane's rope lengths of
    controller.plant_models' grid), whose QPs share their shape and u_op.

    A planned move prepares those its path passes through (:meth:`prepare_along`: in
    :meth:`AntiSwayController.set_target`, or with the move off the control path, on the
    planner's thread); the step's switch then only picks one. An entry is inserted whole
    once built, so the control thread finds none or a whole one (two threads building the
    same model keep the last; each entry is whole).

    Args:
        plant: the plant's parameters. settings: the controller's. sensors: the rig's.
    """

    def __init__(
        self, plant: PlantParams | HoistParams, settings: ControllerSettings, sensors: Sensors
    ):
        self.plant, self.settings, self.sensors = plant, settings, sensors
        self._by_model: dict[PoleModel | HoistModel, Linearisation] = {}

    def serves(self, plant: PlantParams | HoistParams, settings: ControllerSettings) -> bool:
        """Whether it is the schedule of this plant and these settings."""
        same_plant = plant is self.plant or plant == self.plant
        return same_plant and (settings is self.settings or settings == self.settings)

    def get(self, model: HoistModel) -> Linearisation:
        """The linearisation of ``model``, built now if it was not prepared (slow: the
        QP, hundreds of ms the first time in a process, its filter, OSQP's set-up)."""
        lin = self._by_model.get(model)
        if lin is None:
            settings = self.settings
            qp = condensed_qp(model, settings)
            steady = DisturbanceEstimator(model, settings, self.sensors).steady
            lin = Linearisation(
                model,
                qp,
                StepMaps(qp, steady),
                MeasurementCheck(settings, model),
                new_solver(qp, settings),
            )
            self._by_model[model] = lin
        return lin

    def prepare_along(self, model: PoleModel | HoistModel, reference: Reference) -> None:
        """Build the linearisations ``model`` may switch to along the reference's move
        (its ``linearisations``: none for the pole)."""
        for other in model.linearisations(reference, self.settings):
            self.get(other)


__all__ = ["Linearisation", "Schedule"]
