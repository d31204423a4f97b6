"""The hoisting crane's flat output: the load's path gives the whole state and the inputs.

The rope is massless and straight, so the only force on the load besides its weight is
the rope's pull along it: ``m_s (r̈_B + g ẑ) = T_rope n``, n the unit vector from the load
to the trolley (model/hoist.py's ê is −n). With the load's path c(t) = r_B(t) and
``w = c̈ + g ẑ`` (nonlinear, exact; no small-angle step):

    n = w / |w|,   T_rope = m_s |w|
    L = −c_z / n_z                      (the trolley runs at height 0: c_z + L n_z = 0)
    r_T = c + L n,   (x_AB, y_AB) = −L (n_x, n_y)
    (F_x, F_y) = m_t r̈_T,h + T_rope (n_x, n_y)   (the rope pulls the trolley towards the load)
    F_w = m_w L̈ − T_rope                         (model/hoist.py: m_w L̈ = F_w + T_rope)

So the load's position and its derivatives up to the 4th (snap) fix the state
``[x_T, y_T, L, ẋ_T, ẏ_T, L̇, x_AB, y_AB, ẋ_AB, ẏ_AB]`` and the input ``[F_x, F_y, F_w]``:
the load's position is the flat output (Fliess, Lévine, Martin, Rouchon 1995, whose
classic example this crane is). ṅ and L̇ need the jerk, n̈ and L̈ the snap. The
derivatives follow by the quotient rule, as in model/flatness.py: with r = |w|,
``ṙ = n·j``, ``ṅ = (j − n ṙ)/r``, ``r̈ = ṅ·j + n·snap``, ``n̈ = (snap − 2 ṅ ṙ − n r̈)/r``,
and from ``L n_z = −c_z``: ``L̇ = −(ċ_z + L ṅ_z)/n_z``, ``L̈ = −(c̈_z + 2 L̇ ṅ_z + L n̈_z)/n_z``.
Closed form and vectorised over a whole move's samples.

The map needs the load below the trolley (c_z < 0) and the rope pulling upwards
(w_z > 0: the load falls slower than g). A path that breaks either is refused with a
:class:`FlatMapError` naming the sample.
"""

from __future__ import annotations

import numpy as np

from model.flatness import direction
from model.geometry import POS, SWAY, SWAY_RATE, VEL
from model.hoist import HoistParams

#: The least upward component of w = c̈ + g ẑ the map accepts, as a fraction of g: below
#: it the load falls (almost) freely, the rope's direction is undefined (|w| → 0) or
#: points down, and the rope would have to push. A plan keeps a far larger margin
#: (controller/hoist_plan.py's tension floor); this one only keeps the map finite.
MIN_LIFT_FRACTION = 1e-9


class FlatMapError(ValueError):
    """A load path the flat map cannot turn into a hanging crane's motion.

    Attributes:
        index: the first offending sample (row of the path's arrays).
        reason: what is wrong there, in words.
    """

    def __init__(self, index: int, reason: str) -> None:
        self.index, self.reason = index, reason
        super().__init__(f"sample {index}: {reason}")


def hoist_flat_states(
    params: HoistParams, c, v, a, j, snap
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States (n, 10), inputs (n, 3) N and rope tension (n,) N along a load path sampled
    n times.

    Closed form, vectorised over the samples (see the module docstring); checked against
    the Lagrangian's equations of motion (model/hoist.py) in
    tests/model/test_hoist_flatness.py.

    Args:
        params: the crane (masses, g; the length range is not checked here).
        c, v, a, j, snap: the load's position (world frame, the trolley's height is 0, so
            c_z < 0) and its first four derivatives, each (n, 3) (or (3,) for one
            sample), in m, m/s, m/s², m/s³, m/s⁴.

    Raises:
        FlatMapError: a sample has the load at or above the trolley's height, or its
            vertical acceleration at or below −g (free fall: the rope goes slack).
    """
    c, v, a, j, snap = (np.atleast_2d(np.asarray(d, dtype=float)) for d in (c, v, a, j, snap))
    _check_hanging(c, a, params.g)
    r, n, n_dot, n_ddot = direction(a, j, snap, params.g)

    n_z, n_z_dot, n_z_ddot = n[:, 2:], n_dot[:, 2:], n_ddot[:, 2:]
    length = -c[:, 2:] / n_z
    length_dot = -(v[:, 2:] + length * n_z_dot) / n_z
    length_ddot = -(a[:, 2:] + 2.0 * length_dot * n_z_dot + length * n_z_ddot) / n_z

    trolley = c + length * n
    trolley_vel = v + length_dot * n + length * n_dot
    trolley_acc = a + length_ddot * n + 2.0 * length_dot * n_dot + length * n_ddot
    tension = params.m_s * r

    x = np.empty((c.shape[0], 10))
    x[:, POS] = trolley
    x[:, 2:3] = length
    x[:, VEL] = trolley_vel
    x[:, 5:6] = length_dot
    x[:, SWAY] = -length * n[:, :2]
    x[:, SWAY_RATE] = -(length_dot * n[:, :2] + length * n_dot[:, :2])
    u = np.empty((c.shape[0], 3))
    u[:, :2] = params.m_t * trolley_acc[:, :2] + tension * n[:, :2]
    u[:, 2:] = params.m_w * length_ddot - tension
    return x, u, tension[:, 0]


def _check_hanging(c: np.ndarray, a: np.ndarray, g: float) -> None:
    """Raise FlatMapError at the first sample with c_z ≥ 0 or w_z = a_z + g ≤
    MIN_LIFT_FRACTION·g."""
    above = np.flatnonzero(~(c[:, 2] < 0.0))
    if above.size:
        k = int(above[0])
        raise FlatMapError(
            k,
            f"the load's height c_z = {c[k, 2]:.6g} m is not below the trolley's (0): "
            "the rope cannot hang",
        )
    falling = np.flatnonzero(~(a[:, 2] + g > MIN_LIFT_FRACTION * g))
    if falling.size:
        k = int(falling[0])
        raise FlatMapError(
            k,
            f"the load's vertical acceleration a_z = {a[k, 2]:.6g} m/s² is not above "
            f"−g = {-g:.6g} m/s²: it would fall freely and the rope go slack",
        )
