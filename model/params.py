"""Plant parameters: the one place their defaults and physical checks live.

Also :class:`SettingsError`, the error every settings type (here, in ``controller`` and
``sim`` and the shell's) raises for a value it refuses; it lives in the lowest package so
that all of them can raise it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real
from typing import Any, Literal

Configuration = Literal["inverted", "hanging"]


class SettingsError(ValueError):
    """A settings value refused by its type's checks.

    The config loader builds its message (``file: key.path = value: reason``) from the
    attributes, so the words of ``reason`` are free to change.

    Attributes:
        field: the refused attribute, relative to the type that raises (a dotted path for
            a nested one, e.g. ``limits.force_min`` raised by a type that holds ``limits``).
        value: the refused value, as the attribute holds it.
        reason: why, in words that follow the value: ``must be > 0``.
    """

    def __init__(self, field: str, value: Any, reason: str) -> None:
        self.field, self.value, self.reason = field, value, reason
        super().__init__(f"{field} = {value!r}: {reason}")

    def within(self, parent: str) -> SettingsError:
        """The same error as seen from the type holding this one at attribute ``parent``."""
        return SettingsError(f"{parent}.{self.field}", self.value, self.reason)


@dataclass(frozen=True)
class PlantParams:
    """Pendulum (point mass on a massless pole) riding on a cartesian end-effector.

    Defaults: a small robot end-effector balancing a pole — a 2 kg carriage
    (tool flange, gripper and moving linear-axis parts) carrying a 0.2 kg ball on
    a 0.5 m carbon rod. The inverted pole's time constant is then
    1/sqrt(g (m_e+m_s)/(m_e l)) = 0.21 s, a classic cart-pole scale.

    Attributes:
        m_e: end-effector mass, kg (finite, > 0).
        m_s: sphere mass, kg (finite, > 0).
        l: pole length, pivot A to sphere centre B, m (finite, > 0).
        g: gravitational acceleration, m/s² (finite, > 0).
        configuration: ``"inverted"`` (sphere above the pivot) or ``"hanging"``
            (sphere below it, a crane load).
    """

    m_e: float = 2.0
    m_s: float = 0.2
    l: float = 0.5  # noqa: E741 — the physics document's name
    g: float = 9.81
    configuration: Configuration = "inverted"

    def __post_init__(self) -> None:
        for name in ("m_e", "m_s", "l", "g"):
            value = getattr(self, name)
            if not (isinstance(value, Real) and math.isfinite(value) and value > 0):
                raise SettingsError(name, value, "must be a finite number > 0")
        if self.configuration not in ("inverted", "hanging"):
            raise SettingsError(
                "configuration", self.configuration, "must be 'inverted' or 'hanging'"
            )

    @property
    def sign(self) -> float:
        """+1 when the sphere sits above the pivot (inverted), -1 when it hangs below."""
        return 1.0 if self.configuration == "inverted" else -1.0

    @property
    def total_mass(self) -> float:
        """m_e + m_s, kg."""
        return self.m_e + self.m_s

    @property
    def natural_frequency(self) -> float:
        """sqrt(g (m_e+m_s) / (m_e l)), rad/s: the small-angle rate of the sway mode
        (growth rate when inverted, angular frequency when hanging)."""
        return (self.g * self.total_mass / (self.m_e * self.l)) ** 0.5

    def as_vector(self) -> list[float]:
        """[m_e, m_s, l, g], the parameter vector the CasADi functions take."""
        return [self.m_e, self.m_s, self.l, self.g]
