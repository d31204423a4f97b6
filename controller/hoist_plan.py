"""The hoisting crane's plan: the load's path in 3D (lift, travel and lower together) and
the trolley's and winch's motion and forces that carry it there still.

Each move plans the load's path with :class:`controller.reference.Reference` (Ruckig,
then two moving averages, so the snap is bounded and continuous); the crane's flat map
(model/hoist_flatness.py) turns it into the states [x_T, y_T, L, ẋ_T, ẏ_T, L̇, x_AB, y_AB,
ẋ_AB, ẏ_AB], the inputs [F_x, F_y, F_w] N and the rope's tension. Along the path, every
CHECK_SPACING_S, the rope must stay within the winch's range and taut, and the forces
within their limits; a move that breaks a check is replanned with half the acceleration
and jerk, up to PLAN_RETRIES times, then refused (controller/payload_plan.py's pattern).
A new target may come at any moment: the reference splices it in from the path's state
then, so the states and inputs stay continuous (their rates may jump). Like the
reference, the plan holds from the current move's start on: a new target prunes the
path before it.

Heights are the world's, the trolley running at z = 0: the load hangs at c_z < 0 and at
rest the rope is L = −c_z long.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

import numpy as np

from controller.reference import SECOND_AVERAGE, Reference, ReferenceSamples, TargetError
from controller.settings import Limits, ReferenceLimits
from model import SettingsError
from model.hoist import HoistParams
from model.hoist_flatness import FlatMapError, hoist_flat_states

#: The least rope tension a plan may ask for, as a fraction of the load's weight m_s·g.
#: The rope only pulls, and near zero tension it no longer holds the load's sway or its
#: height: a gust, the rope's stretch or a winch lag the plan does not model would
#: slacken it, and a slack rope snaps taut with a jerk. 20 % keeps the load's downward
#: acceleration below 0.8 g with margin for those.
MIN_TENSION_FRACTION = 0.2
#: Replans at half the acceleration and jerk before a move that breaks a check is refused.
PLAN_RETRIES = 4
#: The spacing of the samples on which a move's path is checked, s.
CHECK_SPACING_S = 0.005
#: How far a checked value may pass its bound, relative to the bound: the rounding of the
#: averaged path (its position is a second difference of integrals, a few ulp off even at
#: rest, so a load resting at length_max would fail an exact check).
CHECK_ROUNDING = 1e-9
#: The share of the trolley's force limit the default smoothing leaves for the trolley's
#: lead over the load (see :func:`lead_smoothing`); the rest moves the masses.
LEAD_FORCE_SHARE = 0.5
#: The default smoothing is at least this, s: its second average (SECOND_AVERAGE of it)
#: then spans two check samples, so the check sees the snap's ramps.
MIN_SMOOTHING_S = 2.0 * CHECK_SPACING_S / SECOND_AVERAGE
#: The default per-move limits of the load's path, per axis (x, y, z).
DEFAULT_MOVE = ReferenceLimits(
    velocity=(0.5, 0.5, 0.4), acceleration=(1.0, 1.0, 1.0), jerk=(4.0, 4.0, 4.0)
)


@dataclass(frozen=True)
class HoistLimits:
    """The crane's force limits (the defaults suit model.hoist.HoistParams' lab crane).

    Attributes:
        trolley_force_max: bound on each of |F_x| and |F_y|, N (finite, > 0).
        winch_force_max: bound on |F_w|, N (finite, > 0; the plan also needs it above
            the load's weight, which the winch holds at rest).
    """

    trolley_force_max: float = 60.0
    winch_force_max: float = 40.0

    def __post_init__(self) -> None:
        for name in ("trolley_force_max", "winch_force_max"):
            value = getattr(self, name)
            if not (isinstance(value, Real) and math.isfinite(value) and value > 0):
                raise SettingsError(name, value, "must be a finite number > 0")


def lead_smoothing(params: HoistParams, trolley_force_max: float, move: ReferenceLimits) -> float:
    """The moving average's width τ, s, that leaves the trolley's lead LEAD_FORCE_SHARE of
    its force limit ``trolley_force_max`` N at the move's horizontal jerk limit j.

    The average bounds the load's snap by 2j/τ; the rope's direction then turns by up to
    that over g (model/hoist_flatness.py, small lean), so the trolley, L_max away, leads
    the load by an acceleration of up to L_max·2j/(g τ), which costs m_t times that.
    At least MIN_SMOOTHING_S.
    """
    jerk = max(move.jerk[0], move.jerk[1])
    lead_force = LEAD_FORCE_SHARE * trolley_force_max
    tau = 2.0 * params.m_t * params.length_max * jerk / (params.g * lead_force)
    return max(tau, MIN_SMOOTHING_S)


def path_violation(
    params: HoistParams, times, x, u, tension, travel, forces, force_names
) -> str | None:
    """The first limit the crane's states x (n, 10), inputs u (n, 3) N and rope tension
    (n,) N at ``times`` (n,) s break, in words (what, when, how much and the bound), or None.

    Args:
        travel: (lo, hi), each (3,): the range of [x_T, y_T, L], m (the winch's range
            is params' own).
        forces: (force_min, force_max), each (3,) N: the bounds on [F_x, F_y, F_w].
        force_names: what the messages call each axis' bound (3,).
    """
    floor = MIN_TENSION_FRACTION * params.m_s * params.g
    (lo, hi), (f_lo, f_hi) = travel, forces
    checks = [  # (what, values, unit, the bound's name, the bound, an upper bound?)
        ("rope length L", x[:, 2], "m", "length_min", max(params.length_min, lo[2]), False),
        ("rope length L", x[:, 2], "m", "length_max", min(params.length_max, hi[2]), True),
        ("rope tension T", tension, "N", "MIN_TENSION_FRACTION·m_s·g", floor, False),
    ]
    for axis, name in ((0, "x_T"), (1, "y_T")):
        if math.isfinite(lo[axis]):
            checks.append((f"trolley {name}", x[:, axis], "m", "its workspace", lo[axis], False))
        if math.isfinite(hi[axis]):
            checks.append((f"trolley {name}", x[:, axis], "m", "its workspace", hi[axis], True))
    for axis, what in enumerate(("trolley force F_x", "trolley force F_y", "winch force F_w")):
        name = force_names[axis]
        if f_lo[axis] == -f_hi[axis]:  # one bound on the magnitude
            what = what.replace(" F", " |F") + "|"
            checks.append((what, np.abs(u[:, axis]), "N", name, f_hi[axis], True))
        else:
            checks.append((what, u[:, axis], "N", f"{name}'s lower", f_lo[axis], False))
            checks.append((what, u[:, axis], "N", f"{name}'s upper", f_hi[axis], True))
    for what, values, unit, name, bound, upper in checks:
        k = int(np.argmax(values) if upper else np.argmin(values))
        slack = CHECK_ROUNDING * abs(bound)
        if (values[k] > bound + slack) if upper else (values[k] < bound - slack):
            side = "above" if upper else "below"
            return (
                f"{what} = {values[k]:.4g} {unit} at t = {times[k]:.4g} s is {side} "
                f"{name} = {bound:.4g} {unit}"
            )
    return None


class HoistPlan:
    """The load's planned path and the crane's states and inputs along it.

    Args:
        params: the crane.
        limits: its force limits.
        load: where the load starts, at rest, (3,) m (c_z = −L).
        t: when, s.
        move: the load path's velocity, acceleration and jerk limits per axis.
        smoothing_s: the path's moving-average width τ, s (None: :func:`lead_smoothing`).

    Raises:
        SettingsError: the winch's force limit cannot hold the load.
        TargetError: the start is not a load position at rest the winch reaches.
    """

    def __init__(
        self,
        params: HoistParams,
        limits: HoistLimits = HoistLimits(),
        load=(0.0, 0.0, -1.0),
        t: float = 0.0,
        move: ReferenceLimits = DEFAULT_MOVE,
        smoothing_s: float | None = None,
    ):
        weight = params.m_s * params.g
        if not limits.winch_force_max > weight:
            raise SettingsError(
                "winch_force_max",
                limits.winch_force_max,
                f"must exceed the load's weight m_s·g = {weight:.4g} N, which it holds at rest",
            )
        self._params, self._limits, self._move = params, limits, move
        if smoothing_s is None:
            smoothing_s = lead_smoothing(params, limits.trolley_force_max, move)
        # No box for the path: the checks along it (the rope's length, the load below the
        # trolley) are what bounds it.
        unbounded = Limits(workspace_min=(-math.inf,) * 3, workspace_max=(math.inf,) * 3)
        start = _at_rest_in_range(params, load, "start")
        self._reference = Reference(move, unbounded, start, t, smoothing_s=smoothing_s)

    @property
    def target(self) -> np.ndarray:
        """Where the load's path ends, at rest, (3,) m."""
        return self._reference.target

    @property
    def smoothing_s(self) -> float:
        """The load path's moving-average width τ, s."""
        return self._reference.smoothing_s

    def end_time(self) -> float:
        """When the load arrives at the target at rest, s."""
        return self._reference.end_time()

    def set_target(self, t: float, target) -> float:
        """Replan from the path's state at t s to the load at rest at ``target`` (3,) m;
        returns the move's duration, s.

        A path that breaks a check (rope length, tension, trolley or winch force) is
        replanned with half the acceleration and jerk, up to PLAN_RETRIES times.

        Raises:
            TargetError: the target is not 3 finite numbers, at rest it needs a rope
                outside the winch's range, or its path breaks a check even at
                1/2**PLAN_RETRIES of the acceleration (the message names the check, the
                time, the value and the bound, at the limits asked for and at the
                gentlest: a retarget at speed overshoots further the gentler it brakes).
                The plan is then as it was.
        """
        target = _at_rest_in_range(self._params, target, "target")
        ref = self._reference
        before = ref.snapshot()
        move = self._move
        violations = []
        for _ in range(PLAN_RETRIES + 1):
            try:
                duration = ref.set_target(t, target, move)
            except TargetError as exc:  # Ruckig could not plan it; the reference is as it was
                violations.append(str(exc))
            else:
                violation = self._violation()
                if violation is None:
                    return duration
                violations.append(violation)
                ref.restore(before)
            move = move.gentler()
        raise TargetError(
            f"the load's path to {target.tolist()} breaks a limit: {violations[0]}; and "
            f"at 1/{2**PLAN_RETRIES} of the acceleration and jerk still: {violations[-1]}"
        )

    def sample(self, t0: float, dt: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """States (n+1, 10), inputs (n+1, 3) N and rope tension (n+1,) N at t0 + k·dt,
        k = 0..n (Reference.sample's grid: the MPC's horizon of n steps), t0 from the
        current move's start on; past the end, at rest at the target."""
        return self._flat(self._reference.sample(t0, dt, n))

    def samples_at(self, times) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """States (n, 10), inputs (n, 3) N and rope tension (n,) N at ``times`` (n,) s, from
        the current move's start on."""
        return self._flat(self._reference.samples_at(np.asarray(times, dtype=float)))

    # -- internals ----------------------------------------------------------------------
    def _flat(self, s: ReferenceSamples) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return hoist_flat_states(
            self._params, s.position, s.velocity, s.acceleration, s.jerk, s.snap
        )

    def _violation(self) -> str | None:
        """The first check the reference's move breaks, on samples every CHECK_SPACING_S
        from its start and at its end: what, when, how much and the bound; or None."""
        ref = self._reference
        start, end = ref.start_time, ref.end_time()
        count = int((end - start) / CHECK_SPACING_S) + 1
        times = np.r_[start + CHECK_SPACING_S * np.arange(count), end]
        try:
            x, u, tension = self._flat(ref.samples_at(times))
        except FlatMapError as exc:
            return f"at t = {times[exc.index]:.4g} s, {exc.reason}"
        trolley, winch = self._limits.trolley_force_max, self._limits.winch_force_max
        bound = np.array([trolley, trolley, winch])
        no_box = np.full(3, math.inf)
        names = ("trolley_force_max", "trolley_force_max", "winch_force_max")
        return path_violation(
            self._params, times, x, u, tension, (-no_box, no_box), (-bound, bound), names
        )


def _at_rest_in_range(params: HoistParams, position, what: str) -> np.ndarray:
    """``position`` as a (3,) array, m, if it is 3 finite numbers where the load at rest
    hangs on a rope, L = −z, within the winch's range; else TargetError naming ``what``."""
    try:
        point = np.asarray(position, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise TargetError(f"{what} must be 3 finite numbers (got {position!r})") from exc
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise TargetError(f"{what} must be 3 finite numbers (got {position!r})")
    check_rope_at_rest(params, point, what)
    return point


def check_rope_at_rest(params: HoistParams, point: np.ndarray, what: str) -> None:
    """Raise TargetError naming ``what`` unless the load at rest at ``point`` (3,) m hangs on
    a rope L = −z within the winch's range."""
    if not params.length_min <= -point[2] <= params.length_max:
        raise TargetError(
            f"{what} z = {point[2]:.4g} m: at rest the rope would be L = −z = "
            f"{-point[2]:.4g} m, outside the winch's range "
            f"[{params.length_min:.4g}, {params.length_max:.4g}] m"
        )
