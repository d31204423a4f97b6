"""The names of the control laws a step can use, defined once.

``StepStats.law`` (controller/mpc.py) is one of them, and the bus's message schemas
(``antisway.messages.Command``, ``ControllerStatus``) refuse any other at decode and list
them in their JSON schema. A module of its own so that neither has to import the other's
machinery for a name.
"""

from __future__ import annotations

from typing import Literal

#: ``"mpc"``: OSQP's solution; ``"shifted"``: the previous plan shifted by one stage (OSQP
#: failed); ``"lqr"``: the unconstrained optimum with the reference's preview (no plan to
#: shift).
ControlLaw = Literal["mpc", "shifted", "lqr"]
