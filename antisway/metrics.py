"""Metrics as pure functions on arrays: one home for each definition.

The recorded run's metrics (antisway/run_metrics.py), the status messages'
percentiles (antisway/messages.py), the benchmarks (bench/) and the tests use them:
:func:`spread`, the median/p99/max of a sample; settled means within
``POSITION_TOL_M`` of the target and under ``SWAY_TOL_DEG`` of sway from then on (a
scenario gives its own tolerances); the residual sway is the peak sway from some time
on. The sway angle itself is model's (``model.sway_deg``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Spread(NamedTuple):
    """The median, 99th percentile and maximum of a sample, in its unit."""

    median: float
    p99: float
    max: float


def spread(values) -> Spread:
    """:class:`Spread` of the (non-empty) sample ``values``; ValueError if it is empty."""
    v = np.asarray(values, dtype=float).ravel()
    if not v.size:
        raise ValueError("the spread of an empty sample")
    median, p99 = np.percentile(v, [50, 99])
    return Spread(float(median), float(p99), float(v.max()))


#: Settled: this close to the target, m ...
POSITION_TOL_M = 0.01
#: ... and this little sway, degrees, from then on.
SWAY_TOL_DEG = 0.1


def settle_time(
    t,
    position,
    sway,
    target,
    t_from: float = 0.0,
    position_tol: float = POSITION_TOL_M,
    sway_tol_deg: float = SWAY_TOL_DEG,
    hold_s: float = 0.0,
) -> float | None:
    """Time from ``t_from`` until the run stays settled to its end, s; None if it is not
    settled for at least ``hold_s`` before its last sample.

    Args:
        t: sample times (n,) s.
        position: end-effector positions (n, 3) m.
        sway: sway angles (n,) degrees.
        target: the target (3,) m.
        t_from: when the move started, s; samples before it are ignored.
        position_tol, sway_tol_deg: the settled band, m and degrees.
        hold_s: how long the run must stay settled before it ends, s: a swinging load
            passes under the sway band near each zero crossing, so a run that ends
            there is not settled; about a sway period rules that out.
    """
    t = np.asarray(t, dtype=float)
    after = t >= t_from - 1e-9
    error = np.linalg.norm(
        np.asarray(position, dtype=float) - np.asarray(target, dtype=float), axis=1
    )
    ok = (error <= position_tol) & (np.asarray(sway, dtype=float) <= sway_tol_deg)
    ok, t = ok[after], t[after]
    if not len(ok) or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    first = bad[-1] + 1 if len(bad) else 0
    if t[-1] - t[first] < hold_s - 1e-9:
        return None
    return float(t[first] - t_from)


def residual_sway(t, sway, t_after: float) -> float:
    """The peak sway (degrees) over the samples at or after ``t_after`` s; NaN if none.

    An angle's value at one instant says little (it may be a zero crossing), so the
    residual is the amplitude left from then on: the run must go on for about a sway
    period after ``t_after`` for this to be the amplitude.
    """
    t = np.asarray(t, dtype=float)
    late = np.asarray(sway, dtype=float)[t >= t_after - 1e-9]
    return float(late.max()) if len(late) else float("nan")


def peak_force(u) -> np.ndarray:
    """The largest |force| per axis (3,), N, of forces (n, 3)."""
    return np.abs(np.asarray(u, dtype=float)).max(axis=0)
