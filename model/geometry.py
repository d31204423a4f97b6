"""The state layout and the geometry read off a state: the one home of both.

State ``x = [x_A, y_A, z_A, ẋ_A, ẏ_A, ż_A, x_AB, y_AB, ẋ_AB, ẏ_AB]`` (DESIGN.md's
order); force ``u = [u_x, u_y, u_z]``. Every function takes one state (10,) or many
(..., 10) and returns the matching leading shape.
"""

from __future__ import annotations

import math

import numpy as np

#: State and input sizes.
NX = 10
NU = 3
#: Slices into the state vector: end-effector position and velocity, the sphere's
#: horizontal offset from the pivot (x_AB, y_AB) and its rate.
POS = slice(0, 3)
VEL = slice(3, 6)
SWAY = slice(6, 8)
SWAY_RATE = slice(8, 10)


def sway_angle(x, length: float) -> np.ndarray:
    """The pole's angle from the vertical, rad: asin(√(x_AB² + y_AB²) / l), shape (...).

    The offset is clipped at l (a horizontal pole is 90°), so a measured state just past
    the domain still has an angle.
    """
    x = np.asarray(x, dtype=float)
    return np.arcsin(np.minimum(np.hypot(x[..., 6], x[..., 7]) / length, 1.0))


def sway_deg(x, length: float) -> np.ndarray:
    """:func:`sway_angle` in degrees, shape (...)."""
    return np.degrees(sway_angle(x, length))


def sway_angles(x, length: float) -> np.ndarray:
    """The pole's projected angles (α_x, α_y), rad, shape (..., 2): its angle from the
    vertical seen along y and along x, ``atan(x_AB / h)`` and ``atan(y_AB / h)`` with
    h = √(l² − x_AB² − y_AB²) — what a camera looking along the pole's rest axis, or a
    two-axis gimbal encoder at the pivot, measures. Both configurations: positive with
    the sphere displaced towards +x (+y)."""
    x = np.asarray(x, dtype=float)
    h = np.sqrt(np.maximum(length**2 - x[..., 6] ** 2 - x[..., 7] ** 2, 1e-12 * length**2))
    return np.stack([np.arctan2(x[..., 6], h), np.arctan2(x[..., 7], h)], axis=-1)


def sway_offsets(angles, length: float) -> np.ndarray:
    """The offsets (x_AB, y_AB), m, shape (..., 2), of a pole of length l at the projected
    angles (α_x, α_y) rad (..., 2): the inverse of :func:`sway_angles`."""
    tan = np.tan(np.asarray(angles, dtype=float))
    h = length / np.sqrt(1.0 + (tan**2).sum(axis=-1, keepdims=True))
    return h * tan


def sway_angle_values(offset: list[float], length: float) -> list[float]:
    """:func:`sway_angles` for one state's sway offset [x_AB, y_AB] m on a pole (or
    rope) of ``length`` m: the projected angles [α_x, α_y] rad, the same IEEE operations in
    the same order on Python floats, so the same bits, with one numpy call where that takes
    eight (numpy's arctan2 it must stay: its last bit is not always libm's; on the pair at
    once, it gives each element's bits of a call on that element alone)."""
    x_ab, y_ab = offset
    h = math.sqrt(max(length**2 - x_ab * x_ab - y_ab * y_ab, 1e-12 * length**2))
    return np.arctan2(offset, h).tolist()


def sway_offset_values(angles: list[float], length: float) -> tuple[float, float]:
    """:func:`sway_offsets` for one pair of projected angles [α_x, α_y] rad on a
    pole (or rope) of ``length`` m: the offset (x_AB, y_AB) m, the same bits (numpy's tan,
    the rest on Python floats in the same order)."""
    tan_x, tan_y = np.tan(angles).tolist()
    h = length / math.sqrt(1.0 + (tan_x * tan_x + tan_y * tan_y))
    return h * tan_x, h * tan_y


def sphere_position(x, length: float, sign: float) -> np.ndarray:
    """The sphere's centre B, m, shape (..., 3): A + (x_AB, y_AB, s·√(l² − x_AB² − y_AB²)),
    s = +1 inverted, −1 hanging (``PlantParams.sign``)."""
    x = np.asarray(x, dtype=float)
    r2 = np.minimum(x[..., 6] ** 2 + x[..., 7] ** 2, length**2)
    out = np.array(x[..., POS], dtype=float, copy=True)
    out[..., 0] += x[..., 6]
    out[..., 1] += x[..., 7]
    out[..., 2] += sign * np.sqrt(length**2 - r2)
    return out


def payload_point(x, length: float, sign: float) -> tuple[np.ndarray, np.ndarray]:
    """The payload path's point c = r_B − s·l·ẑ (3,) m and its velocity (3,) m/s for one
    state x (10,): the sphere's position and velocity less its rest offset, so at rest
    c is the end-effector's position (model/flatness.py plans in these coordinates)."""
    values = payload_point_values(x, length, sign)
    return np.array(values[:3]), np.array(values[3:])


def payload_point_values(x, length: float, sign: float) -> tuple[float, ...]:
    """:func:`payload_point` as six floats (c_x, c_y, c_z, ċ_x, ċ_y, ċ_z), for per-step use."""
    p_x, p_y, p_z, v_x, v_y, v_z, o_x, o_y, r_x, r_y = np.asarray(x, dtype=float).tolist()
    h = math.sqrt(max(length * length - o_x * o_x - o_y * o_y, 0.0))
    h_dot = -(o_x * r_x + o_y * r_y) / h if h > 0.0 else 0.0
    return (
        p_x + o_x,
        p_y + o_y,
        p_z + sign * (h - length),
        v_x + r_x,
        v_y + r_y,
        v_z + sign * h_dot,
    )
