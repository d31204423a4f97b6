"""The delay identification's period in C (controller/delay.c), by ctypes.

:class:`controller.delay.DelayIdentifier` takes, every control period, the measured
velocity, the state estimate and the forces sent, and updates its correlations: about ten
small numpy calls, 12 µs (more in the step, among its other work).
:class:`CompiledIdentifier` does the same in one call on one buffer (the state, the force
changes' buffers, the sums and the inputs, its address taken once): 3–4 µs, the inputs'
copies included (an array's address costs 2 µs to take, so they are copied in). The
numpy class stays the reference and the fallback: where no C compiler is found (or the
build fails, with a warning) the loop runs it, with the same delays and correlations to
rounding (tests/controller/test_delay_kernel.py, tests/controller/test_lean_step.py).

The library is built as the length fit's is (controller/length_fit_kernel.py: the
simulator's compiler and flags, model/native.py, into its cache, named by a hash of the
source, the flags and the platform); ``make install`` builds it (:func:`main`), else the
first identifier builds it (a second).
"""

from __future__ import annotations

import ctypes
import itertools
import math
from functools import cache
from pathlib import Path

import numpy as np

from controller.delay import (
    CHOOSE_EVERY,
    FORGET_S,
    MARGIN,
    MIN_CORRELATION,
    SPARE_ROWS,
    correlations,
)
from model import VEL, native
from model.native import cache_dir

#: The kernel's C source.
SOURCE = Path(__file__).with_name("delay.c")

_I64, _F64 = ctypes.c_int64, ctypes.c_double
#: delay.c's flags: the velocity was measured; the forces are given after a gap.
_MEASURED, _GAP = 1, 2
#: The inputs ahead of the forces: the velocity (3), the state estimate (10).
_AHEAD = 13


class _State(ctypes.Structure):
    """delay.c's ``delay_state`` (its fields' meaning there): the head of the buffer."""

    _fields_ = [
        *((name, _I64) for name in ("n", "rows", "choose_every", "p", "updates", "since")),
        ("has_expected", _I64),
        ("has_e_prev", _I64),
        *((name, _F64) for name in ("decay", "min_correlation", "margin", "ee")),
        ("expected", _F64 * 3),
        ("e_prev", _F64 * 3),
        ("a_v", _F64 * 30),
        ("b_v", _F64 * 9),
    ]


class Kernel:
    """The loaded library's function: called with a ``ctypes.c_void_p`` and two Python
    ints (C ints), without ``argtypes`` (whose conversions would double the call's 0.5 µs),
    and holding the GIL (loaded as a ``PyDLL``: a call of a µs that lets go of it may
    wait for another thread to hand it back, a switch interval of 5 ms)."""

    def __init__(self, library: ctypes.PyDLL):
        self.update = library.delay_update

    def __reduce__(self):  # copied or pickled (with an identifier): loaded again
        return load, ()


class CompiledIdentifier:
    """:class:`controller.delay.DelayIdentifier` (its arguments, attributes and methods),
    its update in C (``kernel``: :func:`load`'s)."""

    def __init__(
        self, kernel: Kernel, A: np.ndarray, B: np.ndarray, dt: float, max_steps: int, steps: int
    ):
        n = max_steps + 1
        rows = 2 * n + SPARE_ROWS
        head = ctypes.sizeof(_State) // 8
        self._buffer = np.zeros(head + 4 * rows + 2 * n + _AHEAD + 3 * (n + 1))
        self._n = n
        self._kernel = kernel
        self.steps = min(steps, max_steps)
        self._gap = False  # periods were skipped before the next update
        state = _State.from_buffer(self._buffer)
        state.n, state.rows, state.choose_every, state.p = n, rows, CHOOSE_EVERY, rows - n
        state.decay = math.exp(-dt / FORGET_S)
        state.min_correlation, state.margin = MIN_CORRELATION, MARGIN
        state.a_v[:] = (A - np.eye(A.shape[0]))[VEL].ravel().tolist()
        state.b_v[:] = np.asarray(B)[VEL].ravel().tolist()
        self._bind()

    def _bind(self) -> None:
        """The buffer's views: the state's struct, the sums, the inputs, and its address."""
        self._state = _State.from_buffer(self._buffer)
        sums = ctypes.sizeof(_State) // 8 + 4 * self._state.rows
        self._sums = self._buffer[sums : sums + 2 * self._n]
        self._in = self._buffer[sums + 2 * self._n :]
        self._at = ctypes.c_void_p(self._buffer.ctypes.data)

    def __getstate__(self) -> dict:  # copied or pickled: the buffer, not its views
        views = ("_state", "_sums", "_in", "_at")
        return {k: v for k, v in self.__dict__.items() if k not in views}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind()

    @property
    def correlations(self) -> np.ndarray:
        """The normalised correlation per candidate delay 0…max (max+1,), in [−1, 1]."""
        return correlations(self._sums, self._state.ee)

    def update(self, velocity, x_hat: np.ndarray, sent) -> int:
        """As :meth:`controller.delay.DelayIdentifier.update`."""
        given = self._in
        given[3:_AHEAD] = x_hat
        if self._gap:  # after skipped periods: all the force changes anew
            n = self._n
            given[_AHEAD:] = np.ravel(list(itertools.islice(sent, n + 1)))
            flags = _GAP
            self._gap = False
        else:
            given[_AHEAD : _AHEAD + 3] = sent[0]
            given[_AHEAD + 3 : _AHEAD + 6] = sent[1]
            flags = 0
        if velocity is not None:
            given[0], given[1], given[2] = velocity  # (faster than a slice's, as doubles)
            flags |= _MEASURED
        self.steps = self._kernel.update(self._at, self.steps, flags)
        return self.steps

    def skipped(self) -> None:
        """As :meth:`controller.delay.DelayIdentifier.skipped`."""
        self._gap = True
        self._state.has_expected = self._state.has_e_prev = 0


def load() -> Kernel | None:
    """The kernel: from the cache, or built there with the machine's C compiler first;
    None if there is no compiler or the build failed (warned once)."""
    library = native.loaded_library(SOURCE, "the delay's identification", ctypes.PyDLL)
    return None if library is None else _kernel(library)


@cache
def _kernel(library: ctypes.PyDLL) -> Kernel:
    """One kernel per loaded library."""
    return Kernel(library)


def main() -> None:
    """Build (or find in the cache) the kernel: ``make install``'s."""
    kernel = load()
    where = "compiled" if kernel is not None else "numpy (no C compiler)"
    print(f"delay kernel: {where} (cache {cache_dir()})")
