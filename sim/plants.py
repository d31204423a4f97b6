"""The simulated truth's plant, behind one interface: what the Simulator needs of a kind of
plant (model/kinds.py) besides its step.

- :class:`FixedPole`: model/plant.py's pole of fixed length l on a cartesian end-effector,
  inverted or hanging; the rails' end stops on x, y and z.
- :class:`HoistingCrane`: model/hoist.py's crane, the rope length L a state; the trolley's end
  stops on x and y, the winch's range ``length_min .. length_max`` on L, and a slack rope
  (negative tension) is a fault.

The state layout is the same (10,) for both (``POS`` holds [x_A, y_A, z_A] or
[x_T, y_T, L]), as are the input (3,) N and the load force (3,) N.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

import model
from model.hoist import LENGTH, LENGTH_RATE, HoistParams
from model.kinds import PlantKind, derived, kind_of, load_jacobian
from sim.faults import Fault, FaultKind, fault_of, rope_fault_of

#: The cheap fault checks' margin: an offset below (1 − this)·(length · sin fault angle) is
#: neither a fall nor outside the domain, far above rounding.
_CLEAR_MARGIN = 1e-9


@dataclass(frozen=True)
class Axis:
    """One actuated coordinate (an entry of ``POS``) as its end stop's fault names it.

    Attributes:
        kind: the fault it gives at its stop.
        who: what reaches the stop (``the end-effector``).
        name: the coordinate (``x``).
        travel: what the stops bound (``travel``).
    """

    kind: FaultKind
    who: str
    name: str
    travel: str


@cache
def _impulse_function(kind: PlantKind, p: tuple[float, ...]) -> ca.Function:
    """(x (10,), P (3,) N·s on the load) -> x with q̇ += M⁻¹ J_Bᵀ P, for parameters p."""
    p_dm = ca.DM(list(p))
    x = ca.SX.sym("x", model.N_STATES)
    impulse = ca.SX.sym("P", 3)
    q, _ = model.q_qdot(x)
    dqd = ca.solve(derived(kind).mass_matrix(q, p_dm), load_jacobian(kind)(q, p_dm).T @ impulse)
    x_after = x + model.state_of(ca.DM.zeros(*dqd.shape), dqd)
    return ca.Function("sim_impulse", [x, impulse], [x_after], ["x", "P"], ["x_after"])


class SimPlant(ABC):
    """One simulated plant: its kind, parameters, faults, end stops and rest.

    Args:
        params: the truth's parameters.
        fault_angle: a sway beyond this is a fall, rad.

    Attributes:
        params: as given.
        kind: its kind (the step's key, sim/integrator.py).
        p: the parameter vector (4,) the CasADi Functions take.
        axes: the actuated coordinates (``POS``'s entries), for the end stops' faults.
        hold_force: the input (3,) N that holds it at rest.
        upright: whether it must be balanced (the inverted pole) rather than braked.
    """

    axes: tuple[Axis, Axis, Axis]
    hold_force: np.ndarray
    upright: bool = False

    def __init__(self, params: model.PlantParams | HoistParams, fault_angle: float):
        self.params = params
        self.kind: PlantKind = kind_of(params)
        self.p = np.array(params.as_vector(), dtype=float)
        self._fault_angle = fault_angle
        self._sin2 = (math.sin(fault_angle) * (1 - _CLEAR_MARGIN)) ** 2
        self._impulse = _impulse_function(self.kind, tuple(self.p.tolist()))

    @abstractmethod
    def rest_state(self) -> np.ndarray:
        """The state (10,) a run starts from when none is given."""

    @abstractmethod
    def length(self, x: np.ndarray) -> float:
        """The pole's or rope's length in state x (10,), m."""

    @abstractmethod
    def fault_of(self, x: np.ndarray, t: float) -> Fault | None:
        """The fault (non-finite, domain, fall) a state (10,) at time t s shows, or None."""

    @abstractmethod
    def clear(self, values: list[float]) -> bool:
        """Cheaply: True if the state's floats (10) certainly show none of :meth:`fault_of`'s
        faults (finiteness is checked by the caller); False means: check exactly."""

    @abstractmethod
    def end_stops(self, travel_min, travel_max) -> tuple[np.ndarray, np.ndarray]:
        """The stops (low (3,), high (3,)) of the actuated coordinates ``POS``, m, from the
        sim's ``travel_min``/``travel_max`` (None: unbounded)."""

    def rope_fault(self, x: np.ndarray, u: np.ndarray, f_s: np.ndarray, t: float) -> Fault | None:
        """A fault of the rope in state x (10,) under the input u (3,) N and the load force
        f_s (3,) N at time t s, or None (a pole has none)."""
        return None

    def kick(self, x: np.ndarray, impulse: np.ndarray) -> np.ndarray:
        """The state (10,) just after an impulse (3,) N·s on the load in state x (10,)."""
        return np.array(self._impulse(x, impulse)).reshape(-1)


def _travel(travel_min, travel_max) -> tuple[np.ndarray, np.ndarray]:
    """The stops (low (3,), high (3,)) m of ``travel_min``/``travel_max``, None unbounded."""
    inf = np.full(3, np.inf)
    low = -inf if travel_min is None else np.array(travel_min, dtype=float)
    high = inf if travel_max is None else np.array(travel_max, dtype=float)
    return low, high


class FixedPole(SimPlant):
    """The pole of fixed length on a cartesian end-effector (``model.PlantParams``)."""

    axes = tuple(Axis("travel_limit", "the end-effector", name, "travel") for name in "xyz")

    def __init__(self, params: model.PlantParams, fault_angle: float):
        super().__init__(params, fault_angle)
        self.hold_force = model.Plant(params).equilibrium()[1]
        self.upright = params.sign > 0
        self._clear2 = params.l**2 * self._sin2

    def rest_state(self) -> np.ndarray:
        """At rest at the origin, pole vertical."""
        return np.zeros(model.N_STATES)

    def length(self, x: np.ndarray) -> float:
        """The pole length l, m (any state)."""
        return self.params.l

    def fault_of(self, x: np.ndarray, t: float) -> Fault | None:
        """:func:`sim.faults.fault_of` with the pole length."""
        return fault_of(x, t, self.params.l, self._fault_angle)

    def clear(self, values: list[float]) -> bool:
        """The sway offset below l·sin(fault angle), by a margin."""
        x_ab, y_ab = values[model.SWAY]
        return x_ab * x_ab + y_ab * y_ab < self._clear2

    def end_stops(self, travel_min, travel_max) -> tuple[np.ndarray, np.ndarray]:
        """The rails' stops, ``travel_min``/``travel_max`` on x, y and z."""
        return _travel(travel_min, travel_max)


class HoistingCrane(SimPlant):
    """The hoisting crane (``model.hoist.HoistParams``): the rope length L = x[LENGTH]."""

    axes = (
        Axis("travel_limit", "the trolley", "x", "travel"),
        Axis("travel_limit", "the trolley", "y", "travel"),
        Axis("winch_limit", "the rope", "L", "winch range"),
    )

    def __init__(self, params: HoistParams, fault_angle: float):
        super().__init__(params, fault_angle)
        self.hold_force = np.array([0.0, 0.0, params.winch_hold])
        # Zero-copy evaluation of the tension, once per step.
        self._x_in, self._u_in, self._fs_in = np.zeros(model.N_STATES), np.zeros(3), np.zeros(3)
        self._tension = np.zeros(1)
        self._buffer, self._evaluate = derived("hoist").tension.buffer()
        for i, array in enumerate((self._x_in, self._u_in, self._fs_in, self.p)):
            self._buffer.set_arg(i, memoryview(array))
        self._buffer.set_res(0, memoryview(self._tension))

    def rest_state(self) -> np.ndarray:
        """None: the crane's rope length has no default; raises ValueError."""
        raise ValueError(
            "a hoisting crane needs an initial_state: its rope length L = x[2] has no default "
            f"(the winch's range is {self.params.length_min} .. {self.params.length_max} m)"
        )

    def length(self, x: np.ndarray) -> float:
        """The rope length L = x[LENGTH], m."""
        return float(x[LENGTH])

    def fault_of(self, x: np.ndarray, t: float) -> Fault | None:
        """:func:`sim.faults.rope_fault_of`: with the current rope length."""
        return rope_fault_of(x, t, self._fault_angle)

    def clear(self, values: list[float]) -> bool:
        """L > 0 and the sway offset below L·sin(fault angle), by a margin."""
        length = values[LENGTH]
        x_ab, y_ab = values[model.SWAY]
        return length > 0 and x_ab * x_ab + y_ab * y_ab < length * length * self._sin2

    def end_stops(self, travel_min, travel_max) -> tuple[np.ndarray, np.ndarray]:
        """The trolley's rails on x and y (``travel_min``/``travel_max``'s first two entries;
        their z entry, an end-effector's, does not apply) and the winch's range on L."""
        low, high = _travel(travel_min, travel_max)
        low[LENGTH], high[LENGTH] = self.params.length_min, self.params.length_max
        return low, high

    def tension(self, x: np.ndarray, u: np.ndarray, f_s: np.ndarray) -> float:
        """The rope's tension (HoistPlant.tension's Function), N, in state x (10,) under the
        input u (3,) N and the load force f_s (3,) N; unchecked (the sim's own states)."""
        self._x_in[:], self._u_in[:], self._fs_in[:] = x, u, f_s
        self._evaluate()
        return float(self._tension[0])

    def rope_fault(self, x: np.ndarray, u: np.ndarray, f_s: np.ndarray, t: float) -> Fault | None:
        """``slack_rope`` if the tension is negative: the model's rope, a rod, would push."""
        tension = self.tension(x, u, f_s)
        if tension >= 0:
            return None
        return Fault(
            t,
            "slack_rope",
            f"the rope's tension {tension:.4g} N went negative at t = {t:.4f} s (rope length "
            f"L = {x[LENGTH]:.4g} m, paying out at L̇ = {x[LENGTH_RATE]:.4g} m/s, winch "
            f"force F_w = {u[2]:.4g} N): the rope went slack",
        )


def sim_plant(truth: model.PlantParams | HoistParams, fault_angle: float) -> SimPlant:
    """The :class:`SimPlant` of ``truth``'s kind, with a fall beyond ``fault_angle`` rad."""
    if isinstance(truth, HoistParams):
        return HoistingCrane(truth, fault_angle)
    if isinstance(truth, model.PlantParams):
        return FixedPole(truth, fault_angle)
    raise TypeError(
        f"the simulated truth must be a PlantParams or a HoistParams (got {type(truth).__name__})"
    )
