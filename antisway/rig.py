"""The rig's plant as the shell reads it: the hoisting crane's config type, the geometry
read off a state, and the target frame, one object per kind of plant.

:func:`rig_of` gives a :class:`PoleRig` (model.PlantParams: the pole of fixed length on a
cartesian end-effector, inverted or hanging) or a :class:`HoistRig` (:class:`HoistRigParams`:
the hoisting crane). The metrics, plots, scene, scenarios and the controller node's loop
read a state through it, never by kind.

**The target frame** (every point on the bus: ``target``, ``reference``, ``plan``,
``status.target``, and the scene) is the controller's world frame shifted so that its
origin is :attr:`Rig.origin`: for the poles the world frame itself (origin 0); for the
hoisting crane the load's rest point at the start, under the trolley's home (x = y = 0)
on ``plant.rope_length`` of rope, so a target z = 1.2 on a 2 m rope lifts the load by
1.2 m, to a rope of 0.8 m. The controller (controller/, its workspace box
``controller.limits.workspace_min/max`` included) works in the world frame, where the
trolley runs at z = 0 and the load hangs at z = −L. :meth:`Rig.to_controller` and
:meth:`Rig.from_controller` are the one conversion between the two. The state vectors
(``state``, ``truth``, ``estimate``) are plant coordinates, not points: the hoist's
x[2] is the rope length L.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Literal

import numpy as np

from model import NX, POS, PlantParams, SettingsError, sphere_position, sway_deg
from model.hoist import LENGTH, HoistParams, load_position


@dataclass(frozen=True)
class HoistRigParams(HoistParams):
    """The hoisting crane (``plant.configuration: hoist``): model.hoist.HoistParams and
    the rope at the start.

    Attributes:
        configuration: ``"hoist"``: a trolley in x and y at a fixed height and a winch
            paying out the rope (model/hoist.py); its state's z entry is the rope length
            L, its force limits are [F_x, F_y, F_w] (F_w the winch's, −m_s·g holds the load).
        rope_length: the rope's length at the start, m, the load hanging at rest under
            the trolley at x = y = 0 (the sim's start unless ``sim.initial_state`` says
            otherwise); targets are measured from that rest point (README: the hoisting
            crane). Within [length_min, length_max]; null = length_max.
    """

    configuration: Literal["hoist"] = "hoist"
    rope_length: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.configuration != "hoist":
            raise SettingsError("configuration", self.configuration, "must be 'hoist'")
        length = self.start_length
        if not (math.isfinite(length) and self.length_min <= length <= self.length_max):
            raise SettingsError(
                "rope_length",
                self.rope_length,
                f"must be within the winch's range [length_min, length_max] = "
                f"[{self.length_min}, {self.length_max}] m",
            )

    @property
    def start_length(self) -> float:
        """The rope at the start, m: ``rope_length``, or ``length_max`` if that is unset."""
        return self.length_max if self.rope_length is None else float(self.rope_length)


class Rig(ABC):
    """What the shell reads of a plant's state; see the subclasses.

    Attributes:
        pivot_name, load_name: what the pivot and the load are called (the plots).
        tracked_name: what a target is the position of (``end-effector``, ``load``).
        has_rope: the plant's rope length is a state (metrics and plots show it).
    """

    pivot_name, load_name = "end-effector", "sphere"
    tracked_name = "end-effector"
    has_rope = False

    @property
    @abstractmethod
    def origin(self) -> np.ndarray:
        """The target frame's origin in the controller's world frame (3,), m."""

    def to_controller(self, point) -> np.ndarray:
        """A point (..., 3) m of the target frame in the controller's world frame."""
        return np.asarray(point, dtype=float) + self.origin

    def from_controller(self, point) -> np.ndarray:
        """A point (..., 3) m of the controller's world frame in the target frame."""
        return np.asarray(point, dtype=float) - self.origin

    def in_controller_words(self, point) -> str:
        """`` (the controller's [x, y, z])`` for a target-frame point (3,) m when the two
        frames differ, else empty: for messages that quote the controller's frame."""
        if not np.any(self.origin):
            return ""
        shown = ", ".join(f"{v:.4g}" for v in self.to_controller(point))
        return f" (the controller's [{shown}])"

    def pivot(self, x) -> np.ndarray:
        """The end-effector's (trolley's) position (..., 3), m, world frame, of states
        (..., 10)."""
        return np.array(np.asarray(x, dtype=float)[..., POS])

    @abstractmethod
    def length(self, x) -> np.ndarray:
        """The pole's or rope's length (...,), m, of states (..., 10)."""

    @abstractmethod
    def load(self, x) -> np.ndarray:
        """The sphere's (load's) position (..., 3), m, world frame, of states (..., 10)."""

    def tracked(self, x) -> np.ndarray:
        """The point a target is the position of (..., 3), m, world frame."""
        return self.pivot(x)

    def sway_deg(self, x) -> np.ndarray:
        """The sway angle (...,), degrees: model.sway_deg at each state's length."""
        return sway_deg(x, self.length(x))

    def start_state(self) -> np.ndarray:
        """The state (10,) at rest at the start, the pole or rope vertical."""
        return np.zeros(NX)

    def sim_start(self) -> tuple[float, ...] | None:
        """The sim's start when ``sim.initial_state`` is unset: :meth:`start_state`, or
        None where the simulator's own rest is that (the pole at the origin)."""
        return None

    @abstractmethod
    def rest_pole(self) -> np.ndarray:
        """The vector (3,) m from the pivot to the sphere (load) at rest at the start."""

    @abstractmethod
    def hold(self) -> tuple[float, str]:
        """The z (winch) input that holds the plant at rest, N, and its name in words."""


@dataclass(frozen=True)
class PoleRig(Rig):
    """The pole of fixed length l on a cartesian end-effector: targets are the
    end-effector's positions in the world frame (the target frame's origin is 0)."""

    params: PlantParams

    @property
    def origin(self) -> np.ndarray:
        """0: the world frame."""
        return np.zeros(3)

    def length(self, x) -> np.ndarray:
        """l (...,), m."""
        return np.full(np.shape(x)[:-1], self.params.l)

    def load(self, x) -> np.ndarray:
        """model.sphere_position."""
        return sphere_position(x, self.params.l, self.params.sign)

    def rest_pole(self) -> np.ndarray:
        """[0, 0, ±l]: up when inverted, down when hanging."""
        return np.array([0.0, 0.0, self.params.sign * self.params.l])

    def hold(self) -> tuple[float, str]:
        """The weight (m_e + m_s) g: the z force that holds it."""
        p = self.params
        return p.total_mass * p.g, "the weight (m_e+m_s) g"


@dataclass(frozen=True)
class HoistRig(Rig):
    """The hoisting crane: the trolley at [x_T, y_T, 0], the rope L = x[2] long; targets
    are the load's positions in the target frame (module docstring)."""

    pivot_name, load_name = "trolley", "load"
    tracked_name = "load"
    has_rope = True

    params: HoistRigParams

    @property
    def origin(self) -> np.ndarray:
        """The load at rest at the start: [0, 0, −rope_length]."""
        return self.rest_pole()

    def pivot(self, x) -> np.ndarray:
        """The trolley [x_T, y_T, 0]."""
        out = super().pivot(x)
        out[..., 2] = 0.0
        return out

    def length(self, x) -> np.ndarray:
        """L = x[2]."""
        return np.array(np.asarray(x, dtype=float)[..., LENGTH])

    def load(self, x) -> np.ndarray:
        """model.hoist.load_position: hanging from the trolley on the rope's length."""
        return load_position(x)

    def tracked(self, x) -> np.ndarray:
        """The load."""
        return self.load(x)

    def start_state(self) -> np.ndarray:
        """The trolley at the origin, the load at rest on ``rope_length``."""
        x = np.zeros(NX)
        x[LENGTH] = self.params.start_length
        return x

    def sim_start(self) -> tuple[float, ...]:
        """:meth:`start_state`: the simulated crane has no rest of its own."""
        return tuple(self.start_state().tolist())

    def rest_pole(self) -> np.ndarray:
        """[0, 0, −rope_length]."""
        return np.array([0.0, 0.0, -self.params.start_length])

    def hold(self) -> tuple[float, str]:
        """The winch's hold −m_s g."""
        return self.params.winch_hold, "the winch's hold −m_s g"


def rig_of(plant: PlantParams | HoistRigParams) -> PoleRig | HoistRig:
    """The :class:`Rig` of a config's plant; TypeError for anything else."""
    if isinstance(plant, HoistRigParams):
        return HoistRig(plant)
    if isinstance(plant, PlantParams):
        return PoleRig(plant)
    raise TypeError(f"a rig's plant is PlantParams or HoistRigParams (got {type(plant).__name__})")


__all__ = ["HoistRig", "HoistRigParams", "PoleRig", "Rig", "rig_of"]
