"""Plant parameters: the one place their defaults and physical checks live."""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real
from typing import Literal

Configuration = Literal["inverted", "hanging"]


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
                raise ValueError(f"{name} must be a finite number > 0 (got {value!r})")
        if self.configuration not in ("inverted", "hanging"):
            raise ValueError(
                f"configuration must be 'inverted' or 'hanging' (got {self.configuration!r})"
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
