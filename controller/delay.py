"""The loop's delay, measured from the commands' effect on what the sensors see.

A force sent at period k acts from period k + d on (the link, the drive's dead time and
whatever else nobody wrote down). The end-effector's acceleration answers the force
that acts, so its change from one period to the next, less what the sway does to it,
``Δe_k = Δ(v_{k+1} − v_k − [(A − I) x̂_k]_v)``, follows ``B_v Δu_{k−d}`` for the true d
only. :class:`DelayIdentifier` keeps, for every candidate d up to a bound, the
normalised correlation of the two over the last seconds (exponential forgetting) and
names the best candidate once it is clearly better than the one in use. Needs the
end-effector's velocity (or position) at every control period.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from model import VEL

#: The correlation's memory, s.
FORGET_S = 2.0
#: A candidate is taken when its correlation exceeds this …
MIN_CORRELATION = 0.6
#: … and the current one's by this much.
MARGIN = 0.1
#: The candidates are compared every this many periods (the sums change slowly).
CHOOSE_EVERY = 8
#: Rows the buffers of the forces' changes hold beyond the 2 (max + 1) they use: the
#: window of candidates moves back to their end once every this many periods.
SPARE_ROWS = 64


def correlations(sums: np.ndarray, ee: float) -> np.ndarray:
    """The normalised correlation per candidate delay (n,) from the forgetting sums
    [Σ b_d·Δe (n); Σ |b_d|² (n)] (2n,) and Σ |Δe|² ``ee``."""
    n = sums.size // 2
    return sums[:n] / np.sqrt(np.maximum(sums[n:] * ee, 1e-300))


class DelayIdentifier:
    """The command delay in control periods, from measured velocities and sent forces.

    Args:
        A, B: the model's discretisation at dt (10, 10), (10, 3).
        dt: the control period, s.
        max_steps: the largest delay considered, control periods.
        steps: the delay assumed until the data say otherwise, control periods.
    """

    def __init__(self, A: np.ndarray, B: np.ndarray, dt: float, max_steps: int, steps: int):
        self._A_v = (A - np.eye(A.shape[0]))[VEL]  # (3, 10)
        self._B_v = B[VEL]  # (3, 3)
        self._decay = math.exp(-dt / FORGET_S)
        self._n = max_steps + 1
        self.steps = min(steps, max_steps)
        self._updates = 0  # periods seen (the forces' differences are valid after n + 1)
        # v_k + (A − I)_v x̂_k (v_{k+1} if u held) and the last e, as 3 floats each
        self._expected: list[float] | None = None
        self._e_prev: list[float] | None = None
        # b_d = B_v (u_{k-1-d} − u_{k-2-d}) (3,) and |b_d|² per candidate d, newest first:
        # the rows [p, p + n) of longer buffers, so that a period shifts them by writing
        # the newest at p − 1 instead of moving every row. The n rows before p are free:
        # b_d·Δe goes there, so [b_d·Δe; |b_d|²] is one piece (2n,) of the second buffer,
        # in the order of the sums. At p = n the newest n − 1 go back to the buffers' end,
        # once every SPARE_ROWS periods.
        rows = 2 * self._n + SPARE_ROWS
        self._b = np.zeros((rows, 3))
        self._b2 = np.zeros(rows)
        self._p = rows - self._n
        # the forgetting sums per candidate [Σ λ^(k−i) b_d·Δe_i (n); Σ λ^(k−i) |b_d|² (n)]
        self._sums = np.zeros(2 * self._n)
        self._ee = 0.0
        self._count_since = 0  # updates since the last choice
        self._gap = False  # periods were skipped before the next update

    @property
    def correlations(self) -> np.ndarray:
        """The normalised correlation per candidate delay 0…max (max+1,), in [−1, 1]."""
        return correlations(self._sums, self._ee)

    def update(self, velocity: Sequence[float] | None, x_hat: np.ndarray, sent) -> int:
        """Take period k's measured velocity (3 numbers) m/s (None: not measured this period,
        which restarts the differences), state estimate (10,) and the forces sent before
        it, newest first (u_{k-1}, u_{k-2}, …, N; call it every period: it keeps the
        forces' differences); returns the delay to use, control periods."""
        self._updates += 1
        n = self._n
        # b_d = B_v (u_{k-1-d} − u_{k-2-d}): the change of the force that acted over the
        # last period if the delay is d; the newest is d = 0, the others shift down
        # (ndarray.dot: the same products as @, without the matmul ufunc's dispatch)
        if self._gap:  # after skipped periods: all of them anew from the forces
            forces = np.array(list(itertools.islice(sent, n + 1)))
            p = self._p = len(self._b) - n
            b = self._b[p:] = (forces[:n] - forces[1 : n + 1]).dot(self._B_v.T)
            self._b2[p:] = (b * b).sum(axis=1)
            self._gap = False
        else:
            p = self._p - 1
            if p < n:  # the newest n − 1 rows go back to the buffers' end
                end = len(self._b) - n + 1
                self._b[end:] = self._b[n : 2 * n - 1]
                self._b2[end:] = self._b2[n : 2 * n - 1]
                p = end - 1
            self._p = p
            b0 = self._B_v.dot(sent[0] - sent[1], out=self._b[p])
            self._b2[p] = b0.dot(b0)
        if velocity is None:
            self._expected = self._e_prev = None
            return self.steps
        velocity = tuple(map(float, velocity))
        # 3 values' sums and differences in floats: numpy's arithmetic, without its calls
        if self._expected is not None and self._updates > n + 1:
            x = self._expected
            e = [velocity[0] - x[0], velocity[1] - x[1], velocity[2] - x[2]]
            if self._e_prev is not None:
                x = self._e_prev
                de = [e[0] - x[0], e[1] - x[1], e[2] - x[2]]
                lam = self._decay
                self._b[p : p + n].dot(np.array(de), out=self._b2[p - n : p])
                self._sums = lam * self._sums + self._b2[p - n : p + n]
                ee = de[0] * de[0] + de[1] * de[1] + de[2] * de[2]  # |Δe|², in dot's order
                self._ee = lam * self._ee + ee
                self._count_since += 1
                if self._count_since >= CHOOSE_EVERY:
                    self._count_since = 0
                    self._choose()
            self._e_prev = e
        x = self._A_v.dot(x_hat).tolist()
        self._expected = [velocity[0] + x[0], velocity[1] + x[1], velocity[2] + x[2]]
        return self.steps

    def skipped(self) -> None:
        """Periods passed without an update (states the loop did not answer): the forces'
        history is rebuilt at the next update, and no difference spans the gap (the
        velocities' change over two periods is not one period's response)."""
        self._gap = True
        self._expected = self._e_prev = None

    def _choose(self) -> None:
        rho = self.correlations
        best = int(np.argmax(rho))
        if rho[best] > MIN_CORRELATION and rho[best] > rho[self.steps] + MARGIN:
            self.steps = best
