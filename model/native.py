"""Compiled C for the simulator and the controller: the machine's compiler, the flags,
the cache, and the build.

The simulator's step (sim/integrator.py: CasADi's generated C) and the controller's
kernels (the length fit's arithmetic, controller/length_fit_kernel.py; the delay's
identification, controller/delay_kernel.py: :func:`loaded_library`) are built with the
same compiler and flags into the same cache: ``$ANTISWAY_CACHE`` (default
``$XDG_CACHE_HOME/antisway``, else ``~/.cache/antisway``), each library named by a hash
of its source, the flags and the platform. Without a compiler each runs its Python form,
with the same results.
"""

from __future__ import annotations

import ctypes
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

#: The compile command after the compiler: optimised, no contraction of a·b + c into one
#: rounding (which would change the bits), ``sqrt`` without its ``errno`` branch (the same
#: bits), position independent, a shared library.
COMPILE_FLAGS = ("-O3", "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared")

#: C compilers tried in this order when ``CC`` is unset.
COMPILERS = ("cc", "gcc", "clang")


class CompileError(RuntimeError):
    """A library could not be built or loaded (the message says why)."""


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
    """Where compiled libraries are kept (see the module docstring)."""
    given = os.environ.get("ANTISWAY_CACHE")
    if given:
        return Path(given)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "antisway"


def build_library(source: str, command: list[str], library: Path) -> None:
    """Compile C ``source`` with the compiler ``command`` into ``library``: into a
    temporary file beside it, then renamed into place, so a reader never sees half a
    library.

    Raises:
        CompileError: the compiler failed (the end of its output in the message).
    """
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
                f"{shlex.join(command)} failed ({result.returncode}) on {library.stem}.c: "
                f"{result.stderr.strip()[-500:]}"
            )
        os.replace(built, library)


def library_path(directory: Path, stem: str, source: str) -> Path:
    """Where the library ``stem`` built from C ``source`` is kept in ``directory``: named
    by a hash of the source, the compile flags and the platform."""
    key = hashlib.sha256(
        "\0".join([source, *COMPILE_FLAGS, sys.platform, platform.machine()]).encode()
    ).hexdigest()[:16]
    return directory / f"{stem}-{key}.so"


def cached_library(source: str, stem: str, compiler: tuple[str, ...], directory: Path) -> Path:
    """The library ``stem`` of C ``source`` in ``directory``'s cache
    (:func:`library_path`), built there with ``compiler`` first if it is not.

    Raises:
        CompileError: the compiler failed, or the library could not be written.
    """
    library = library_path(directory, stem, source)
    if not library.exists():
        try:
            build_library(source, list(compiler), library)
        except OSError as e:
            raise CompileError(f"{stem} could not be built at {library}: {e}") from e
    return library


def loaded_library(source: Path, what: str, loader: type[ctypes.CDLL]) -> ctypes.CDLL | None:
    """A controller kernel's library: the C file ``source`` built with the machine's
    compiler into the cache (or found there), loaded by ``loader`` (``ctypes.CDLL``, or
    ``ctypes.PyDLL`` to keep the GIL); None if there is no compiler or the build failed,
    which is warned once per process (``what``: whose arithmetic then runs in numpy)."""
    compiler = find_compiler()  # (looked up here: a test may replace it)
    return _loaded(source, what, loader, compiler and tuple(compiler), cache_dir())


@cache
def _loaded(
    source: Path,
    what: str,
    loader: type[ctypes.CDLL],
    compiler: tuple[str, ...] | None,
    directory: Path,
) -> ctypes.CDLL | None:
    """:func:`loaded_library`'s choice, made (and a failed build reported) once."""
    if compiler is None:
        return None
    try:
        library = cached_library(
            source.read_text(encoding="utf-8"), source.stem, compiler, directory
        )
        try:
            return loader(str(library))
        except OSError as e:
            raise CompileError(f"{what}'s kernel {library} would not load: {e}") from e
    except CompileError as e:
        warnings.warn(f"{e}; {what} runs in numpy instead", stacklevel=4)
        return None
