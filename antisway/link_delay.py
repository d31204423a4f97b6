"""The link's own delay in control periods, from the round trips the sim measures.

The sim times each command it takes from its state's put to the command's arrival
(``SimStatus.round_trips_us``). A command arriving r s after its state was put reaches
the rig floor(r / dt) periods after the period it answers, whatever the plant does. The
controller compensates at least that (:meth:`controller.mpc.AntiSwayController.
set_delay_floor`): the response alone cannot show it while the rig plays each late
command's period from the plan of the one before it (``Command.ahead``).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

#: The round trips kept, the newest: about 2 s at 200 Hz.
KEPT = 400
#: The share of the round trips the compensated delay covers: the commands later than
#: that get their period's force from the plan of the one before.
SHARE = 0.9
#: A new value is taken once this many statuses in a row agree on it.
AGREE = 2


class LinkDelay:
    """The link's delay, control periods, from the sim's statuses.

    Args:
        dt: the control period, s.
        max_steps: the largest delay reported, control periods.
    """

    def __init__(self, dt: float, max_steps: int):
        self.dt = dt
        self.max_steps = max_steps
        self.steps = 0
        self._round_trips: deque[float] = deque(maxlen=KEPT)
        self._candidate, self._agreed = 0, 0

    def update(self, round_trips_us) -> int | None:
        """Take one status's round trips, µs; returns the new delay in control periods
        when it changes, else None."""
        self._round_trips.extend(
            r for r in round_trips_us if isinstance(r, int | float) and 0 <= r < 6e7
        )
        if not self._round_trips:
            return None
        late_s = float(np.quantile(self._round_trips, SHARE)) * 1e-6
        steps = min(math.floor(late_s / self.dt), self.max_steps)
        if steps == self.steps:
            self._agreed = 0
            return None
        self._agreed = self._agreed + 1 if steps == self._candidate else 1
        self._candidate = steps
        if self._agreed < AGREE:
            return None
        self.steps, self._agreed = steps, 0
        return steps
