"""Experiment: OSQP code generation of the controller's QP, ``python -m bench.codegen``.

1. Runs our controller in the benchmark's closed loop (bench/run.py's move) and
   records the QP it solves each step: the bounds l, u and whether it reset the warm
   start (a recording proxy in the controller's ``solver``).
2. Replays that sequence through osqp-python with fixed rho (adaptive rho off), the
   only mode embedded ``vectors`` code has, for a few rho: iteration counts.
3. Generates C code (``parameters='vectors'``) of the same QP and settings into a
   temporary directory, builds it offline with CMake (pybind11 from PyPI, no
   download), imports it, and replays the sequence through both osqp-python
   (``update`` + ``solve``, as the controller calls it) and the generated module
   (``update_data_vec`` + ``solve``), interleaved step by step, timing each.

Writes bench/codegen.md and prints it. Generated code is never kept.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import osqp

from antisway.config import Config, load_config
from antisway.metrics import spread
from bench.episode import CONFIG, run_episode, us
from controller import AntiSwayController
from controller.solver import QPSolver, osqp_settings

RESULTS = Path(__file__).with_name("codegen.md")
FIXED_RHOS = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
EXTENSION = "emosqp_bench"


class _Recorder:
    """Stands in for the controller's solver (controller.solver.QPSolver) and records
    the bounds of each solve and whether the warm start was reset before it."""

    def __init__(self, solver):
        self._solver = solver
        self.steps: list[tuple[np.ndarray, np.ndarray, bool]] = []
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None
        self._reset = False

    def update_bounds(self, l, u):  # noqa: E741
        self._bounds = (l.copy(), u.copy())
        self._solver.update_bounds(l, u)

    def warm_start(self, x, y):
        self._reset = True
        self._solver.warm_start(x, y)

    def solve(self):
        self.steps.append((*self._bounds, self._reset))
        self._reset = False
        return self._solver.solve()

    def __getattr__(self, name):
        return getattr(self._solver, name)


def record(cfg: Config, episodes: int):
    """The QP sequence of ``episodes`` closed-loop runs of our controller: (qp, steps)."""
    steps, last = [], {}
    # The longest time limit allowed (one period), so that load rarely changes the path.
    solver = dataclasses.replace(cfg.controller.solver, time_limit_fraction=1.0)
    settings = dataclasses.replace(cfg.controller, solver=solver)

    def make_law():
        ctl = AntiSwayController(cfg.plant, settings, cfg.sensors)
        recorder = _Recorder(ctl.solver)
        ctl.solver = recorder
        last.update(recorder=recorder, qp=ctl.qp)
        return ctl, None, {}

    for _ in range(episodes):
        run_episode(cfg, make_law)
        steps += last["recorder"].steps
    return last["qp"], steps


def replay_python(qp, steps, settings: dict) -> np.ndarray:
    """Iterations per step of OSQP (through the controller's QPSolver) on the sequence."""
    solver = QPSolver(qp.P, qp.q, qp.A, qp.l0, qp.u0, settings)
    zero = np.zeros(qp.A.shape[1])
    iters = []
    for lo, hi, reset in steps:
        solver.update_bounds(lo, hi)
        if reset:
            solver.warm_start(zero, qp.y_rest)
        iters.append(solver.solve().iterations)
    return np.array(iters)


def build(qp, settings: dict, workdir: Path):
    """Generate, build and import the extension; returns (module, build seconds)."""
    solver = osqp.OSQP()
    solver.setup(qp.P, qp.q, qp.A, qp.l0, qp.u0, **settings)
    src, out = workdir / "src", workdir / "build"
    solver.codegen(
        str(src),
        parameters="vectors",
        extension_name=EXTENSION,
        compile=False,  # profiling_enable=True fails to import: undefined symbol osqp_toc
    )
    out.mkdir()
    pybind11_dir = subprocess.check_output(
        [sys.executable, "-m", "pybind11", "--cmakedir"], text=True
    ).strip()
    t0 = time.monotonic()
    for cmd in (
        [
            "cmake",
            str(src),
            "-DFETCHCONTENT_TRY_FIND_PACKAGE_MODE=ALWAYS",
            f"-Dpybind11_DIR={pybind11_dir}",
            f"-DPYTHON_EXECUTABLE={sys.executable}",
            "-DCMAKE_BUILD_TYPE=Release",
        ],
        ["make", "-j2", EXTENSION],
    ):
        done = subprocess.run(cmd, cwd=out, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(
                f"{' '.join(cmd[:2])} failed:\n{done.stdout[-2000:]}{done.stderr[-2000:]}"
            )
    seconds = time.monotonic() - t0
    so = next(out.glob(f"{EXTENSION}*.so"))
    spec = importlib.util.spec_from_file_location(EXTENSION, so)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, seconds


def compare(qp, steps, settings: dict, cg_settings: dict, module) -> dict:
    """Interleaved replay, per step: osqp-python's public ``update`` + ``solve``, the
    controller's QPSolver ``update_bounds`` + ``solve`` (both ``settings``), and the
    generated module's ``update_data_vec`` + ``solve`` (built with ``cg_settings``).
    ``diff``: largest |δb| difference generated vs osqp-python where both converged."""
    public = osqp.OSQP()
    public.setup(qp.P, qp.q, qp.A, qp.l0, qp.u0, **settings)
    ours = QPSolver(qp.P, qp.q, qp.A, qp.l0, qp.u0, settings)
    cap = settings["max_iter"]
    zero = np.zeros(qp.A.shape[1])
    out = {k: [] for k in ("py", "ours", "cg", "py_it", "cg_it", "py_run", "diff")}
    for lo, hi, reset in steps:
        t0 = time.perf_counter_ns()
        public.update(l=lo, u=hi)
        if reset:
            public.warm_start(x=zero, y=qp.y_rest)
        res = public.solve(raise_error=False)
        t1 = time.perf_counter_ns()
        ours.update_bounds(lo, hi)
        if reset:
            ours.warm_start(zero, qp.y_rest)
        ours.solve()
        t2 = time.perf_counter_ns()
        module.update_data_vec(l=lo, u=hi)
        x, _, _, iters, _ = module.solve()  # its run time is 0 without profiling
        t3 = time.perf_counter_ns()
        out["py"].append(t1 - t0)
        out["ours"].append(t2 - t1)
        out["cg"].append(t3 - t2)
        out["py_it"].append(res.info.iter)
        out["cg_it"].append(iters)
        out["py_run"].append(res.info.run_time * 1e6)
        if max(iters, res.info.iter) < cap:
            out["diff"].append(np.abs(x[: qp.nb] - res.x[: qp.nb]).max())
    r = {k: np.array(v) for k, v in out.items()}
    for k in ("py", "ours", "cg"):
        r[k] = us(r[k])
    return r


def _cells(values) -> str:
    return " | ".join(f"{v:.1f}" for v in spread(values))


def _its(v: np.ndarray, cap: int) -> str:
    return f"{' / '.join(f'{x:.0f}' for x in spread(v))}; {int(np.sum(v >= cap))} at max_iter {cap}"


def report(cfg: Config, episodes: int = 4) -> list[str]:
    """The experiment's markdown section (also when the build fails: it says why)."""
    qp, steps = record(cfg, episodes)
    # Without the time limit, so that iteration counts do not depend on the machine's load.
    base = osqp_settings(cfg.controller.solver, cfg.controller.dt)
    base.pop("time_limit")
    cap = base["max_iter"]
    lines = [
        "## OSQP code generation of our QP (bench/codegen.py)",
        "",
        f"QP: {qp.A.shape[1]} variables, {qp.A.shape[0]} rows, nnz(A) {qp.A.nnz}; "
        f"{len(steps)} recorded closed-loop steps ({episodes} episodes of the move).",
        "",
        "Iterations on the recorded sequence, median / p99 / max:",
        "",
        f"- osqp-python, our settings (adaptive rho every {base['adaptive_rho_interval']} "
        f"iterations): {_its(replay_python(qp, steps, base), cap)}",
    ]
    fixed = {}
    for rho in FIXED_RHOS:
        fixed[rho] = replay_python(qp, steps, dict(base, rho=rho, adaptive_rho=False))
        lines.append(f"- osqp-python, fixed rho {rho:g}: {_its(fixed[rho], cap)}")
    # Generate with the fixed rho that fails least often, then has the lowest p99.
    rho = min(fixed, key=lambda r: (np.sum(fixed[r] >= cap), np.percentile(fixed[r], 99)))
    lines.append("")
    with tempfile.TemporaryDirectory(prefix="antisway-codegen-") as tmp:
        try:
            cg_settings = dict(base, rho=rho, adaptive_rho=False)
            module, seconds = build(qp, cg_settings, Path(tmp))
        except Exception as exc:
            return [*lines, f"**Build failed**: {type(exc).__name__}: {exc}", ""]
        r = compare(qp, steps, base, cg_settings, module)
    lines += [
        f"Generated with `parameters='vectors'` and the best fixed rho above, {rho:g} "
        "(embedded code has no rho adaptation); built offline with CMake in "
        f"{seconds:.0f} s wall. osqp-python runs our settings (adaptive rho), as the "
        "controller does; both without the time limit.",
        "",
        "| what | median µs | p99 µs | max µs | notes |",
        "|---|---:|---:|---:|---|",
        f"| osqp-python OSQP.update(l, u) + solve | {_cells(r['py'])} | "
        f"iterations {_its(r['py_it'], cap)} |",
        f"| controller.solver.QPSolver update_bounds + solve | {_cells(r['ours'])} | "
        "same iterations (same solver and settings) |",
        f"| generated update_data_vec(l, u) + solve | {_cells(r['cg'])} | "
        f"iterations {_its(r['cg_it'], cap)} |",
        f"| osqp-python: OSQP's own run time | {_cells(r['py_run'])} | |",
        "",
        "Ratio of medians, generated / osqp-python: "
        f"{np.median(r['cg']) / np.median(r['py']):.2f}; generated / QPSolver: "
        f"{np.median(r['cg']) / np.median(r['ours']):.2f}. "
        f"Largest difference of the correction δb between the two where both converged: "
        f"{r['diff'].max(initial=0.0):.2e} (eps 1e-4; the generated module cannot reset its "
        "warm start, the controller does when nothing was active).",
        "",
    ]
    return lines


def main() -> int:
    text = "\n".join(report(load_config(CONFIG))) + "\n"
    RESULTS.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
