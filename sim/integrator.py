"""The truth's step: ``substeps`` RK4 substeps of the nonlinear dynamics over dt, in C.

``(x (10,), u (3,) N, f_s (3,) N, p (4,), dt s) -> x after dt``, with the force on the
end-effector ``u`` and on the sphere ``f_s`` held over the step and ``p = [m_e, m_s, l,
g]`` (``PlantParams.as_vector``). The parameters and dt are inputs, so one function
serves every plant of a configuration.

Two forms of the same arithmetic:

- **compiled**: CasADi's C code of one substep, looped ``substeps`` times (``mapaccum``),
  built with the machine's C compiler into a shared library and loaded with
  ``casadi.external``;
- **casadi**: the same substep unrolled into one SX function and run by CasADi's virtual
  machine, where no compiler is found (or it fails, with a warning).

Both apply the same IEEE operations to the same operands in the same order (the C is
built without fused multiply-adds), so they give the same bits (tests/sim/test_integrator.py).

The library is cached in ``$ANTISWAY_CACHE`` (default ``$XDG_CACHE_HOME/antisway``, else
``~/.cache/antisway``), named by a hash of its C source, the compile flags and the
platform: a changed plant derivation or CasADi version gets a new file, and processes that
start together share one (each writes its own temporary file and renames it into
place). ``make install`` builds the default substeps of both configurations
(:func:`main`); any other is built at its first use, in about a second.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import warnings
from functools import cache
from pathlib import Path
from typing import Literal

import casadi as ca

import model
from model import Configuration
from sim.settings import SimSettings

#: Where a step runs: CasADi's generated C, compiled here, or CasADi's virtual machine.
Backend = Literal["compiled", "casadi"]

#: The compile command after the compiler: optimised, position independent, a shared
#: library, and no contraction of a·b + c into one rounding (which would change the bits).
COMPILE_FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")

#: C compilers tried in this order when ``CC`` is unset.
COMPILERS = ("cc", "gcc", "clang")


class CompileError(RuntimeError):
    """The generated step could not be built or loaded (the message says why)."""


def _name(configuration: Configuration, substeps: int) -> str:
    return f"sim_step_{configuration}_{substeps}"


@cache
def _substep(configuration: Configuration) -> ca.Function:
    """One RK4 substep: (x (10,), u (3,), f_s (3,), p (4,), h s) -> x after h."""
    f = model.casadi_functions(configuration).dynamics
    x = ca.SX.sym("x", model.N_STATES)
    u = ca.SX.sym("u", model.N_INPUTS)
    f_s = ca.SX.sym("f_s", 3)
    p = ca.SX.sym("p", 4)
    h = ca.SX.sym("h")
    k1 = f(x, u, f_s, p)
    k2 = f(x + h / 2 * k1, u, f_s, p)
    k3 = f(x + h / 2 * k2, u, f_s, p)
    k4 = f(x + h * k3, u, f_s, p)
    x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4", [x, u, f_s, p, h], [x_next], ["x", "u", "f_s", "p", "h"], ["x_next"])


@cache
def casadi_step(configuration: Configuration, substeps: int) -> ca.Function:
    """The step for CasADi's virtual machine: the substeps unrolled into one SX function
    (common subexpressions shared), (x, u, f_s, p, dt) -> x_next."""
    substep = _substep(configuration)
    x = ca.SX.sym("x", model.N_STATES)
    u = ca.SX.sym("u", model.N_INPUTS)
    f_s = ca.SX.sym("f_s", 3)
    p = ca.SX.sym("p", 4)
    dt = ca.SX.sym("dt")
    h = dt / substeps
    xi = x
    for _ in range(substeps):
        xi = substep(xi, u, f_s, p, h)
    return ca.Function(
        _name(configuration, substeps),
        [x, u, f_s, p, dt],
        [xi],
        ["x", "u", "f_s", "p", "dt"],
        ["x_next"],
        {"cse": True},
    )


def _looped_step(configuration: Configuration, substeps: int) -> ca.Function:
    """The step for code generation: one substep's code in a loop (``mapaccum``), so the C
    is about ``substeps`` times smaller than the unrolled function's and builds in about
    a second."""
    loop = _substep(configuration).mapaccum("substeps", substeps, [0], [0])
    x = ca.MX.sym("x", model.N_STATES)
    u = ca.MX.sym("u", model.N_INPUTS)
    f_s = ca.MX.sym("f_s", 3)
    p = ca.MX.sym("p", 4)
    dt = ca.MX.sym("dt")
    trajectory = loop(
        x,
        ca.repmat(u, 1, substeps),
        ca.repmat(f_s, 1, substeps),
        ca.repmat(p, 1, substeps),
        ca.repmat(dt / substeps, 1, substeps),
    )
    return ca.Function(
        _name(configuration, substeps),
        [x, u, f_s, p, dt],
        [trajectory[:, -1]],
        ["x", "u", "f_s", "p", "dt"],
        ["x_next"],
    )


def find_compiler() -> list[str] | None:
    """The C compiler command: ``$CC`` (split like a shell word list) if set, else the
    first of :data:`COMPILERS` on PATH; None if there is none."""
    given = os.environ.get("CC")
    if given:
        command = shlex.split(given)
        return command if shutil.which(command[0]) else None
    found = next((path for name in COMPILERS if (path := shutil.which(name))), None)
    return [found] if found else None


def cache_dir() -> Path:
    """Where compiled steps are kept (see the module docstring)."""
    given = os.environ.get("ANTISWAY_CACHE")
    if given:
        return Path(given)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "antisway"


def _generated_source(function: ca.Function) -> str:
    generator = ca.CodeGenerator(f"{function.name()}.c", {"with_header": False})
    generator.add(function)
    return generator.dump()


def _build(source: str, command: list[str], library: Path) -> None:
    """Compile ``source`` into ``library``: into a temporary file beside it, then renamed
    into place, so a reader never sees half a library."""
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent) as work:
        c_file = Path(work) / f"{library.stem}.c"
        c_file.write_text(source, encoding="utf-8")
        built = Path(work) / library.name
        result = subprocess.run(
            [*command, *COMPILE_FLAGS, str(c_file), "-o", str(built), "-lm"],
            capture_output=True,
            text=True,
            check=False,
        )
        if result.returncode != 0:
            raise CompileError(
                f"{shlex.join(command)} failed ({result.returncode}) on the generated "
                f"step: {result.stderr.strip()[-500:]}"
            )
        os.replace(built, library)


def compiled_step(
    configuration: Configuration, substeps: int, compiler: tuple[str, ...], directory: Path
) -> ca.Function:
    """The compiled step, (x, u, f_s, p, dt) -> x_next, from ``directory``'s cache or
    built there with ``compiler`` first. The cache's key leaves the compiler out: any
    compiler gives the same bits (IEEE operations, no contraction).

    Raises:
        CompileError: the compiler failed, or the library would not load.
    """
    function = _looped_step(configuration, substeps)
    source = _generated_source(function)
    key = hashlib.sha256(
        "\0".join([source, *COMPILE_FLAGS, sys.platform, platform.machine()]).encode()
    ).hexdigest()[:16]
    library = directory / f"{function.name()}-{key}.so"
    if not library.exists():
        try:
            _build(source, list(compiler), library)
        except OSError as e:
            raise CompileError(f"the compiled step could not be built at {library}: {e}") from e
    try:
        return ca.external(function.name(), str(library))
    except RuntimeError as e:
        raise CompileError(f"the compiled step {library} would not load: {e}") from e


def step_function(configuration: Configuration, substeps: int) -> tuple[ca.Function, Backend]:
    """The step, (x, u, f_s, p, dt) -> x_next, and where it runs: compiled if a C
    compiler is found (built or taken from the cache), else CasADi's."""
    compiler = find_compiler()
    return _chosen(configuration, substeps, compiler and tuple(compiler), cache_dir())


@cache
def _chosen(
    configuration: Configuration,
    substeps: int,
    compiler: tuple[str, ...] | None,
    directory: Path,
) -> tuple[ca.Function, Backend]:
    """:func:`step_function`'s choice, made (and a failed build reported) once per process."""
    if compiler is not None:
        try:
            return compiled_step(configuration, substeps, compiler, directory), "compiled"
        except CompileError as e:
            warnings.warn(f"{e}; the simulator steps in CasADi instead", stacklevel=3)
    return casadi_step(configuration, substeps), "casadi"


def main() -> None:
    """Build (or find in the cache) the default step of both configurations."""
    for configuration in ("inverted", "hanging"):
        function, backend = step_function(configuration, SimSettings().substeps)
        print(f"sim step {function.name()}: {backend} (cache {cache_dir()})")
