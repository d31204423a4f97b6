"""Why the simulator stops integrating: :class:`Fault`, its kinds, and the checks of a state."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

import model
from model.hoist import LENGTH

#: Why the simulator can stop integrating (see :class:`Fault`).
FaultKind = Literal["fall", "domain", "non_finite", "travel_limit", "winch_limit", "slack_rope"]


@dataclass(frozen=True)
class Fault:
    """Why the simulator stopped integrating.

    Attributes:
        t: sim time of detection (the end of the bad step), s.
        kind: ``"fall"`` (sway beyond fault_angle_deg), ``"domain"`` (pole or rope at or
            beyond horizontal, or a rope length not positive), ``"non_finite"`` (a NaN or inf
            in the state), ``"travel_limit"`` (the end-effector or trolley reached an end stop
            of its rails), ``"winch_limit"`` (the hoist's rope reached an end of the winch's
            range) or ``"slack_rope"`` (the hoist's rope tension went negative).
        reason: human-readable, with the numbers.
    """

    t: float
    kind: FaultKind
    reason: str


def fault_of(x: np.ndarray, t: float, length: float, fault_angle: float) -> Fault | None:
    """The fault a state (10,) of the fixed pole at time t (s) shows, or None if it is good.

    Checked in this order: non-finite, outside the domain (x_AB² + y_AB² ≥ l²),
    sway angle above ``fault_angle`` (rad). ``length`` is the pole length l, m.
    """
    return _non_finite(x, t) or _sway_fault(x, t, length, fault_angle, "pole length l")


def rope_fault_of(x: np.ndarray, t: float, fault_angle: float) -> Fault | None:
    """:func:`fault_of` for the hoisting crane's state (10,), with its current rope length
    L = x[LENGTH] (m), which must be positive."""
    bad = _non_finite(x, t)
    if bad is not None:
        return bad
    length = float(x[LENGTH])
    if not length > 0:
        reason = f"rope length L = {length:.6g} m is not positive at t = {t:.4f} s"
        return Fault(t, "domain", reason)
    return _sway_fault(x, t, length, fault_angle, "rope length L")


def _non_finite(x: np.ndarray, t: float) -> Fault | None:
    if np.all(np.isfinite(x)):
        return None
    bad = np.flatnonzero(~np.isfinite(x)).tolist()
    return Fault(t, "non_finite", f"state entries {bad} became non-finite at t = {t:.4f} s")


def _sway_fault(
    x: np.ndarray, t: float, length: float, fault_angle: float, what: str
) -> Fault | None:
    """Outside the domain or beyond the fault angle, for a pole or rope of ``length`` m
    (``what`` names it in the reason)."""
    offset = float(np.hypot(*x[model.SWAY]))
    if not offset < length:
        return Fault(
            t,
            "domain",
            f"sphere offset sqrt(x_AB²+y_AB²) = {offset:.6g} m reached the {what} = "
            f"{length:.6g} m at t = {t:.4f} s: the {what.split()[0]} is horizontal or beyond",
        )
    angle = float(model.sway_angle(x, length))
    if angle > fault_angle:
        return Fault(
            t,
            "fall",
            f"sway angle {np.degrees(angle):.2f}° exceeded fault_angle_deg = "
            f"{np.degrees(fault_angle):.2f}° at t = {t:.4f} s",
        )
    return None
