"""The simulator's step time: the plant's step function alone (compiled C and CasADi's
virtual machine) and ``Simulator.step`` with its sensors, per shipped config.

    .venv/bin/python -m bench.sim_step [--steps 6000]

``Simulator.step`` runs a closed loop (an LQR written here holds the pole, after a push)
so that the inverted pole stays up; only the step is timed. Prints median and p99, µs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.linalg import solve_discrete_are

from antisway.config import load_config
from model import Plant
from sim import Simulator
from sim.integrator import casadi_step, step_function

CONFIGS = ("config/default.yaml", "config/hanging.yaml")


def spread(seconds: list[float]) -> str:
    us = np.array(seconds) * 1e6
    return f"median {np.median(us):6.1f} µs, p99 {np.percentile(us, 99):6.1f} µs"


def time_function(function, args: list[np.ndarray], calls: int) -> list[float]:
    """Each call's time of ``function`` evaluated in place through its buffer, s."""
    buffer, evaluate = function.buffer()
    for i, array in enumerate(args):
        buffer.set_arg(i, memoryview(array))
    out = np.zeros(10)
    buffer.set_res(0, memoryview(out))
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        evaluate()
        times.append(time.perf_counter() - start)
    return times[calls // 10 :]


def time_simulator(path: str, steps: int) -> tuple[list[float], str]:
    """Each ``Simulator.step``'s time, s, on ``path``'s config, and its integrator."""
    cfg = load_config(path)
    sim = Simulator(cfg.truth, cfg.sim, cfg.sim_dt, cfg.sim_sensors)
    plant = Plant(cfg.truth)
    Ad, Bd = plant.discretize(cfg.sim_dt)
    Q, R = 10.0 * np.eye(10), 0.01 * np.eye(3)
    P = solve_discrete_are(Ad, Bd, Q, R)
    K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    u_eq = plant.equilibrium()[1]
    sim.push([0.01, 0.005, 0.0])
    times = []
    for _ in range(steps):
        u = u_eq - K @ sim.state
        start = time.perf_counter()
        sim.step(u)
        times.append(time.perf_counter() - start)
    assert sim.fault is None, sim.fault
    return times[steps // 10 :], sim.integrator


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6000)
    args = parser.parse_args(argv)
    for path in CONFIGS:
        cfg = load_config(path)
        p, substeps = cfg.truth, cfg.sim.substeps
        inputs = [
            np.full(10, 0.01),
            np.array([0.0, 0.0, p.total_mass * p.g]),
            np.zeros(3),
            np.array(p.as_vector()),
            np.array([cfg.sim_dt]),
        ]
        function, backend = step_function(p.configuration, substeps)
        forms = {"CasADi": casadi_step(p.configuration, substeps)}
        if backend == "compiled":
            forms = {"compiled": function, **forms}
        for form, f in forms.items():
            print(f"{path}: step function, {form}: {spread(time_function(f, inputs, args.steps))}")
        times, integrator = time_simulator(path, args.steps)
        print(f"{path}: Simulator.step with sensors ({integrator}): {spread(times)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
