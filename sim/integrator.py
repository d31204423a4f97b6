"""The truth's step: ``substeps`` RK4 substeps of the nonlinear dynamics over dt, in C.

``(x (10,), u (3,) N, f_s (3,) N, p (4,), dt s) -> x after dt``, with the input ``u`` (the
end-effector's force, or the trolley's and the winch's) and the force on the load ``f_s``
held over the step and ``p`` the plant's parameter vector (``PlantParams.as_vector``,
``HoistParams.as_vector``). The parameters and dt are inputs, so one function serves every
plant of a kind (model/kinds.py: ``inverted``, ``hanging``, ``hoist``).

With drives in speed mode (``ActuatorSettings.mode``) the step is ``(z (13,), v_sp (3,) m/s,
w (3,) N, f_s, p, d (10,), dt) -> (z_next (13,), u_end (3,) N)``: the state with the drive's
force integral ``z = [x, ∫u dt]``, the speed setpoints and the force noise held over the
step, the drive vector (sim/speed_drive.py), and the drive's force at the step's end.

Two forms of the same arithmetic:

- **compiled**: CasADi's C code of one substep (its common subexpressions shared), looped
  ``substeps`` times (``mapaccum``), built with the machine's C compiler into a shared
  library and loaded with ``casadi.external``;
- **casadi**: the same substep unrolled into one SX function and run by CasADi's virtual
  machine, where no compiler is found (or it fails, with a warning).

Both apply the same IEEE operations to the same operands in the same order, so they give
the same bits (tests/sim/test_integrator.py, tests/sim/test_hoist_sim.py): the C is built
without fused multiply-adds and without fast-math, and its ``fmin``/``fmax`` (the speed
drive's clips) are the virtual machine's (:data:`_PRELUDE`). What makes it fast, all
without changing a bit (instructions per step 35 k -> 22 k in force mode, 58 k -> 31 k in
speed mode; python -m bench.sim_step's medians on this project's 2-core machine, busy,
9.8 -> 7.2 µs and 15-20 -> 9 µs): the substep's shared subexpressions (16 % fewer
operations in force mode, 33 % in speed mode), ``-O3``, and no function calls inside the
arithmetic: CasADi's helpers (``casadi_sq``, ``casadi_fmin``) are global functions, which
a shared library calls through its PLT, spilling every live register at each call, unless
static (the code generator's ``static_aux``); ``fmin``/``fmax`` are libm calls unless
given inline; and ``sqrt`` keeps a branch to libm for ``errno`` unless
``-fno-math-errno``.

The library is cached in ``$ANTISWAY_CACHE`` (default ``$XDG_CACHE_HOME/antisway``, else
``~/.cache/antisway``), named by a hash of its C source, the compile flags and the
platform: a changed plant derivation or CasADi version gets a new file, and processes that
start together share one (each writes its own temporary file and renames it into
place). ``make install`` builds the default substeps of every kind (:func:`main`); any
other is built at its first use, in one to four seconds.
"""

from __future__ import annotations

import warnings
from functools import cache
from pathlib import Path
from typing import Literal

import casadi as ca

import model
from model.kinds import KINDS, PlantKind, derived
from model.native import CompileError, cache_dir, cached_library, find_compiler
from sim.settings import DriveMode, SimSettings
from sim.speed_drive import N_DRIVE, drive_force, speed_rhs

#: Where a step runs: CasADi's generated C, compiled here, or CasADi's virtual machine.
Backend = Literal["compiled", "casadi"]

#: C put before CasADi's generated code: ``fmin``/``fmax`` inline and the virtual
#: machine's: the number that is not NaN, and ``x`` on a tie (so ``fmin(+0., -0.)`` is
#: +0., where glibc's gives -0.).
_PRELUDE = """\
#include <math.h>
static inline double antisway_fmin(double x, double y) { return (y < x || x != x) ? y : x; }
static inline double antisway_fmax(double x, double y) { return (y > x || x != x) ? y : x; }
#define fmin antisway_fmin
#define fmax antisway_fmax
"""

#: Each mode's step inputs between the state and dt: (name, size). Force mode's state is x
#: (10,); speed mode's z = [x, ∫u dt] (13,) (sim/speed_drive.py), d its drive vector.
_INPUTS: dict[DriveMode, tuple[tuple[str, int], ...]] = {
    "force": (("u", model.N_INPUTS), ("f_s", 3), ("p", 4)),
    "speed": (
        ("v_sp", model.N_INPUTS),
        ("w", model.N_INPUTS),
        ("f_s", 3),
        ("p", 4),
        ("d", N_DRIVE),
    ),
}
_STATE = {"force": model.N_STATES, "speed": model.N_STATES + model.N_INPUTS}
_STATE_NAME = {"force": "x", "speed": "z"}


def _name(kind: PlantKind, substeps: int, mode: DriveMode) -> str:
    return f"sim_step_{kind}_{substeps}" if mode == "force" else f"sim_speed_step_{kind}_{substeps}"


def _symbols(symbol: type[ca.SX] | type[ca.MX], mode: DriveMode):
    """The step's state and inputs as ``symbol`` (ca.SX or ca.MX) symbols."""
    state = symbol.sym(_STATE_NAME[mode], _STATE[mode])
    return state, [symbol.sym(name, n) for name, n in _INPUTS[mode]]


@cache
def _substep(kind: PlantKind, mode: DriveMode = "force") -> ca.Function:
    """One RK4 substep: (x (10,), u (3,), f_s (3,), p (4,), h s) -> x after h; in speed
    mode (z (13,), v_sp, w, f_s, p, d, h) -> z after h."""
    f = derived(kind).dynamics if mode == "force" else speed_rhs(kind)
    x, args = _symbols(ca.SX, mode)
    h = ca.SX.sym("h")
    k1 = f(x, *args)
    k2 = f(x + h / 2 * k1, *args)
    k3 = f(x + h / 2 * k2, *args)
    k4 = f(x + h * k3, *args)
    x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    state = _STATE_NAME[mode]
    names = [state, *(name for name, _ in _INPUTS[mode]), "h"]
    return ca.Function("rk4", [x, *args, h], [x_next], names, [f"{state}_next"], {"cse": True})


def _outputs(kind: PlantKind, mode: DriveMode, end, args) -> tuple[list, list[str]]:
    """The step's outputs at its end state: x_next; in speed mode z_next and the drive's
    force there, u_end (3,) N."""
    if mode == "force":
        return [end], ["x_next"]
    return [end, drive_force(kind)(end[: model.N_STATES], *args)], ["z_next", "u_end"]


@cache
def casadi_step(kind: PlantKind, substeps: int, mode: DriveMode = "force") -> ca.Function:
    """The step for CasADi's virtual machine: the substeps unrolled into one SX function
    (common subexpressions shared), (x, u, f_s, p, dt) -> x_next; in speed mode
    (z, v_sp, w, f_s, p, d, dt) -> (z_next, u_end)."""
    substep = _substep(kind, mode)
    x, args = _symbols(ca.SX, mode)
    dt = ca.SX.sym("dt")
    h = dt / substeps
    xi = x
    for _ in range(substeps):
        xi = substep(xi, *args, h)
    outputs, out_names = _outputs(kind, mode, xi, args)
    return ca.Function(
        _name(kind, substeps, mode),
        [x, *args, dt],
        outputs,
        [*substep.name_in()[:-1], "dt"],
        out_names,
        {"cse": True},
    )


def _looped_step(kind: PlantKind, substeps: int, mode: DriveMode) -> ca.Function:
    """The step for code generation: one substep's code in a loop (``mapaccum``), so the C
    is about ``substeps`` times smaller than the unrolled function's and builds in about
    a second."""
    substep = _substep(kind, mode)
    loop = substep.mapaccum("substeps", substeps, [0], [0])
    x, args = _symbols(ca.MX, mode)
    dt = ca.MX.sym("dt")
    trajectory = loop(
        x,
        *(ca.repmat(a, 1, substeps) for a in args),
        ca.repmat(dt / substeps, 1, substeps),
    )
    outputs, out_names = _outputs(kind, mode, trajectory[:, -1], args)
    return ca.Function(
        _name(kind, substeps, mode),
        [x, *args, dt],
        outputs,
        [*substep.name_in()[:-1], "dt"],
        out_names,
    )


def _generated_source(function: ca.Function) -> str:
    """The C of ``function``: :data:`_PRELUDE` and CasADi's code, its helpers static."""
    options = {"with_header": False, "static_aux": True}
    generator = ca.CodeGenerator(f"{function.name()}.c", options)
    generator.add(function)
    return _PRELUDE + generator.dump()


def compiled_step(
    kind: PlantKind,
    substeps: int,
    compiler: tuple[str, ...],
    directory: Path,
    mode: DriveMode = "force",
) -> ca.Function:
    """The compiled step, (x, u, f_s, p, dt) -> x_next (speed mode: as
    :func:`casadi_step`'s), from ``directory``'s cache or built there with ``compiler``
    first (:func:`compiled_function`).

    Raises:
        CompileError: the compiler failed, or the library would not load.
    """
    return compiled_function(_looped_step(kind, substeps, mode), compiler, directory)


def compiled_function(
    function: ca.Function, compiler: tuple[str, ...], directory: Path
) -> ca.Function:
    """``function`` (an SX or MX Function of doubles) as C compiled with ``compiler``, from
    ``directory``'s cache or built there first. The cache's key leaves the compiler out:
    any compiler gives the same bits (IEEE operations, no contraction).

    Raises:
        CompileError: the compiler failed, or the library would not load.
    """
    library = cached_library(_generated_source(function), function.name(), compiler, directory)
    try:
        return ca.external(function.name(), str(library))
    except RuntimeError as e:
        raise CompileError(f"the compiled step {library} would not load: {e}") from e


def step_function(
    kind: PlantKind, substeps: int, mode: DriveMode = "force"
) -> tuple[ca.Function, Backend]:
    """The step of a plant of ``kind`` with drives in ``mode``, (x, u, f_s, p, dt) -> x_next
    (speed mode: :func:`casadi_step`'s), and where it runs: compiled if a C compiler is found
    (built or taken from the cache), else CasADi's."""
    compiler = find_compiler()
    return _chosen(kind, substeps, mode, compiler and tuple(compiler), cache_dir())


@cache
def _chosen(
    kind: PlantKind,
    substeps: int,
    mode: DriveMode,
    compiler: tuple[str, ...] | None,
    directory: Path,
) -> tuple[ca.Function, Backend]:
    """:func:`step_function`'s choice, made (and a failed build reported) once per process."""
    if compiler is not None:
        try:
            return compiled_step(kind, substeps, compiler, directory, mode), "compiled"
        except CompileError as e:
            warnings.warn(f"{e}; the simulator steps in CasADi instead", stacklevel=3)
    return casadi_step(kind, substeps, mode), "casadi"


def main() -> None:
    """Build (or find in the cache) the default step of every kind of plant, both modes."""
    for kind in KINDS:
        for mode in ("force", "speed"):
            function, backend = step_function(kind, SimSettings().substeps, mode)
            print(f"sim step {function.name()}: {backend} (cache {cache_dir()})")
