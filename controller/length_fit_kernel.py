"""The length fit's hot arithmetic in C (controller/length_fit.c), by ctypes.

:class:`controller.adaptation.LengthEstimator` scans a window's residual sum of squares
over 9–41 pole lengths, a few times per fit, each a simulation of the pendulum over the
window's 30–200 knots: in numpy, hundreds of small calls (~1.6–1.7 ms per fit on the
recorded windows, inline in a library loop's step). In C: the record's terms
(``_Record.terms``), the simulation (``_Pendulum.simulate``), the residual sums
(``LengthEstimator._residuals``) and the residuals' correlation
(``LengthEstimator._correlation``), about 2 µs per length; a fit takes ~0.4 ms. The numpy
code in controller/adaptation.py stays the reference and the fallback: where no C
compiler is found (or the build fails, with a warning) the fit runs it, with the same
results to rounding (tests/controller/test_length_fit_kernel.py).

The library is built with the simulator's compiler and flags (model/native.py:
:func:`~model.native.find_compiler`, :data:`~model.native.COMPILE_FLAGS`, no fused
multiply-adds) into its cache (:func:`~model.native.cache_dir`), named by a hash of the
C source, the flags and the platform, so an edited source is rebuilt; ``make install``
builds it (:func:`main`), else it is built when the first estimator is made (a second).
"""

from __future__ import annotations

import ctypes
from functools import cache
from pathlib import Path

import numpy as np

from model import native
from model.native import cache_dir

#: The kernel's C source.
SOURCE = Path(__file__).with_name("length_fit.c")

#: The doubles a record keeps for its calls' scratch (more are allocated as needed).
_SCRATCH = 256

#: The record's arrays of doubles and of indices, in the struct's order.
_DOUBLES = ("h", "jumps", "bend", "r2", "r2_dot", "r2_ddot", "lift")
_INDICES = ("kicks", "at")


class _CRecord(ctypes.Structure):
    """length_fit.c's ``length_fit_record``: a window's terms (adaptation._Terms) and its
    offsets, as pointers into the buffers :class:`Record` keeps."""

    _fields_ = [
        ("n_k", ctypes.c_int64),
        ("n_s", ctypes.c_int64),
        ("n_p", ctypes.c_int64),
        *((name, ctypes.c_void_p) for name in (*_DOUBLES, *_INDICES, "weight", "offsets")),
    ]


class Record:
    """A window's record in the kernel's form: ``adaptation._Record.terms`` worked out in C
    (length_fit.c's ``length_fit_terms``) from the sway samples' ``times`` (n_s,) s and
    ``offsets`` (n_s, 2) m, the ``knots`` (n_k,) s and the end-effector's ``positions``
    (n_k, 3) m there, and the ``pushes``' times (n_pushes,) s, the rates read over
    ``smoothing_s`` s; kept in one buffer of doubles and one of indices (int64), with the
    struct pointing into them and the scratch its calls take (a record is fitted by one
    thread at a time: ctypes lets go of the GIL in a call).

    Raises:
        ValueError: fewer than two knots, or no sway sample.
    """

    def __init__(self, kernel: Kernel, times, offsets, knots, positions, pushes, smoothing_s):
        n_k, n_s, n_pushes = np.size(knots), np.size(times), np.size(pushes)
        if n_k < 2 or n_s < 1:
            raise ValueError("a record needs two position samples and a sway sample")
        if np.shape(positions) != (n_k, 3) or np.shape(offsets) != (n_s, 2):
            raise ValueError("a record's positions are (n_k, 3), its offsets (n_s, 2)")
        # its inputs, one after the other: knots, positions, times, offsets, pushes
        given = np.concatenate(
            [np.ravel(a) for a in (knots, positions, times, offsets, pushes)], dtype=np.float64
        )
        n_int = n_k - 1
        sizes = (n_int, 3 * n_k, 2 * n_k, n_int, n_int, n_int, n_int, n_s)  # + offsets
        n_doubles = sum(sizes) + 2 * n_s
        # one buffer: the terms' doubles, their indices (int64), work (4 n_k), scratch
        self._buffer = np.empty(n_doubles + n_pushes + n_s + 4 * n_k + _SCRATCH)
        self._indices = self._buffer[n_doubles : n_doubles + n_pushes + n_s].view(np.int64)
        at = self._buffer.ctypes.data
        index, work = at + 8 * n_doubles, at + 8 * (n_doubles + n_pushes + n_s)
        source = given.ctypes.data
        n_p = kernel.terms(
            n_k, n_s, n_pushes, source, source + 8 * n_k, source + 8 * 4 * n_k,
            source + 8 * (4 * n_k + n_s), source + 8 * (4 * n_k + 3 * n_s), smoothing_s, at,
            index, work,
        )  # fmt: skip
        if n_p < 0:
            raise ValueError("a record needs two position samples and a sway sample")
        pointers = []
        for size in sizes:
            pointers.append(at)
            at += 8 * size
        self.struct = _CRecord(
            n_k, n_s, n_p, *pointers[: len(_DOUBLES)], index, index + 8 * n_p, pointers[-1], at
        )
        self.pointer = ctypes.addressof(self.struct)
        self.n_k, self.n_s, self.n_p = n_k, n_s, n_p
        self._sizes = sizes
        self._scratch = self._buffer[-_SCRATCH:]
        self._scratch_at = work + 8 * 4 * n_k

    def terms(self) -> dict[str, np.ndarray]:
        """The terms the kernel worked out, as ``adaptation._Terms``' fields (views)."""
        names = (*_DOUBLES, "weight")
        out, start = {}, 0
        for name, size in zip(names, self._sizes, strict=True):
            out[name] = self._buffer[start : start + size]
            start += size
        out["jumps"] = out["jumps"].reshape(self.n_k, 3)
        out["bend"] = out["bend"].reshape(self.n_k, 2)
        out["kicks"] = self._indices[: self.n_p]
        out["at"] = self._indices[self.n_p : self.n_p + self.n_s]
        return out

    def scratch(self, n: int) -> tuple[np.ndarray, int]:
        """A scratch array of ``n`` or more doubles and its address (grown as needed)."""
        if self._scratch.size < n:
            self._scratch = np.empty(max(n, 2 * self._scratch.size))
            self._scratch_at = self._scratch.ctypes.data
        return self._scratch, self._scratch_at


#: The starts' codes (length_fit.c's start_columns): 1 at rest, 0 free.
_STARTS = {
    starts: np.array(starts, dtype=np.int64)
    for starts in ((True,), (False,), (True, False), (False, True))
}
_STARTS_AT = {starts: codes.ctypes.data for starts, codes in _STARTS.items()}


class Kernel:
    """The loaded library's functions, on numpy arrays. The pendulum: stiffness
    (k₀ + k₁·z̈)/l, ``a0`` = k₀·l m/s², ``a1`` = k₁·l, and ``sign`` (+1 inverted: it
    grows, −1 hanging: it swings), as ``adaptation._Pendulum``'s."""

    def __init__(self, library: ctypes.CDLL):
        i64, f64, ptr = ctypes.c_int64, ctypes.c_double, ctypes.c_void_p
        self._simulate = library.length_fit_simulate
        self._simulate.argtypes = [ptr, i64, ptr, f64, f64, f64, ptr, ptr]
        self._residuals = library.length_fit_residuals
        self._residuals.argtypes = [ptr, i64, ptr, f64, f64, f64, i64, ptr, ptr]
        self._correlation = library.length_fit_correlation
        self._correlation.argtypes = [ptr, f64, f64, f64, f64, i64, ptr]
        for function in (self._simulate, self._residuals, self._correlation):
            function.restype = ctypes.c_int
        self._quadratic = library.length_fit_quadratic
        self._quadratic.argtypes = [i64, ptr, ptr, ptr]
        self._quadratic.restype = ctypes.c_int
        self.terms = library.length_fit_terms
        self.terms.argtypes = [i64, i64, i64, ptr, ptr, ptr, ptr, ptr, f64, ptr, ptr, ptr]
        self.terms.restype = i64

    def __reduce__(self):  # copied or pickled (with an estimator): loaded again
        return load, ()

    def record(self, times, offsets, knots, positions, pushes, smoothing_s: float) -> Record:
        """A window's :class:`Record` (its arguments')."""
        return Record(self, times, offsets, knots, positions, pushes, smoothing_s)

    def simulate(
        self, record: Record, lengths: np.ndarray, a0: float, a1: float, sign: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """As ``adaptation._Pendulum.simulate``: forced (n_s, n_l, 2) m and bases
        (n_s, n_l, 4 + n_p) at ``lengths`` (n_l,) m."""
        lengths = np.ascontiguousarray(lengths, dtype=np.float64)
        n_l = lengths.size
        forced = np.empty((record.n_s, n_l, 2))
        bases = np.empty((record.n_s, n_l, 4 + record.n_p))
        status = self._simulate(
            record.pointer, n_l, lengths.ctypes.data, a0, a1, sign,
            forced.ctypes.data, bases.ctypes.data,
        )  # fmt: skip
        if not _check(status):
            raise ArithmeticError(f"the length fit's kernel failed ({status})")
        return forced, bases

    def residuals(
        self,
        record: Record,
        lengths: np.ndarray,
        a0: float,
        a1: float,
        sign: float,
        starts: tuple[bool, ...],
    ) -> np.ndarray | None:
        """As ``adaptation.LengthEstimator._residuals`` at ``lengths`` (n_l,) m (not ln l):
        the residual sums (len(starts), n_l) m², a row per start (True at rest, False
        free); None where a normal matrix is not positive definite (numpy's to judge)."""
        n_l, n_starts = lengths.size, len(starts)
        codes, chosen = _STARTS_AT.get(starts), None
        if codes is None:  # (not a fit's: kept alive over the call)
            chosen = np.array(starts, dtype=np.int64)
            codes = chosen.ctypes.data
        scratch, at = record.scratch(n_l + n_starts * n_l)
        scratch[:n_l] = lengths
        status = self._residuals(
            record.pointer, n_l, at, a0, a1, sign, n_starts, codes, at + 8 * n_l
        )  # fmt: skip
        if _check(status):
            return scratch[n_l : n_l + n_starts * n_l].reshape(n_starts, n_l).copy()
        return None

    def correlation(
        self, record: Record, length: float, a0: float, a1: float, sign: float, at_rest: bool
    ) -> tuple[float, float] | None:
        """``adaptation.LengthEstimator._correlation``'s sums at ``length`` m: of the
        squared residuals and of their lag-one products (both axes), m², the start's
        nuisances fitted (``at_rest``: :meth:`residuals`'s); None as there."""
        scratch, at = record.scratch(2)
        status = self._correlation(record.pointer, length, a0, a1, sign, int(at_rest), at)
        return (float(scratch[0]), float(scratch[1])) if _check(status) else None

    def quadratic(self, x: np.ndarray, f: np.ndarray) -> tuple[float, float] | None:
        """``adaptation._parabola``'s least-squares quadratic c₂·x² + c₁·x + c₀ through
        (x (n,), f (n,)), 3 ≤ n ≤ 64: (c₂, c₁), as ``np.polyfit(x, f, 2)[:2]`` to
        rounding; None if its columns are dependent (numpy's to judge)."""
        n = x.size
        buffer = np.empty(2 * n + 3)
        buffer[:n] = x
        buffer[n : 2 * n] = f
        at = buffer.ctypes.data
        if self._quadratic(n, at, at + 8 * n, at + 16 * n) != 0:
            return None
        return float(buffer[2 * n]), float(buffer[2 * n + 1])


def _check(status: int) -> bool:
    """Whether a kernel's call succeeded (False: a matrix numpy is to judge)."""
    if status == -1:
        raise MemoryError("the length fit's kernel ran out of memory")
    if status == -3:
        raise ValueError("a record's sway sample or kick is outside its knots")
    return status == 0


def load() -> Kernel | None:
    """The kernel: from the cache, or built there with the machine's C compiler first;
    None if there is no compiler or the build failed (warned once)."""
    library = native.loaded_library(SOURCE, "the length fit", ctypes.CDLL)
    return None if library is None else _kernel(library)


@cache
def _kernel(library: ctypes.CDLL) -> Kernel:
    """One kernel per loaded library."""
    return Kernel(library)


def main() -> None:
    """Build (or find in the cache) the kernel: ``make install``'s."""
    kernel = load()
    where = "compiled" if kernel is not None else "numpy (no C compiler)"
    print(f"length fit kernel: {where} (cache {cache_dir()})")
