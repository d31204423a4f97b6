"""The simulator's step time: the plant's step function alone (compiled C and CasADi's
virtual machine) and ``Simulator.step`` with its sensors, per shipped config.

    .venv/bin/python -m bench.sim_step [--steps 6000]

Each config's step in its drive mode (``sim.actuator.mode``): force mode on
config/default.yaml and config/hanging.yaml, speed mode (the drives' speed loops inside
the step) on config/crane_hoist.yaml. ``Simulator.step`` runs the rig the sim node runs
(``Config.rig_sim``) in a closed loop so that it stays in range: an LQR written here holds
the pole (after a push) in force mode, zero speed setpoints hold the crane in speed mode;
only the step is timed. Prints median and p99, µs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.linalg import solve_discrete_are

import model
from antisway.config import Config, load_config
from model import Plant
from model.kinds import kind_of
from sim import Simulator
from sim.integrator import casadi_step, step_function
from sim.plants import sim_plant
from sim.speed_drive import drive_vector

CONFIGS = ("config/default.yaml", "config/hanging.yaml", "config/crane_hoist.yaml")


def spread(seconds: list[float]) -> str:
    us = np.array(seconds) * 1e6
    return f"median {np.median(us):6.1f} µs, p99 {np.percentile(us, 99):6.1f} µs"


def step_inputs(cfg: Config) -> list[np.ndarray]:
    """The step function's inputs for ``cfg``'s plant and drive mode: the sim's start state
    with 0.01 added to every entry, the force that holds the plant at rest (force mode) or
    0.01 m/s setpoints and no noise (speed mode), no wind, the plant's parameters (4,), (the
    drive vector (10,),) dt (1,) s."""
    p, sim = cfg.truth, cfg.rig_sim
    start = np.zeros(model.N_STATES) if sim.initial_state is None else np.array(sim.initial_state)
    x = start + 0.01
    params, dt = np.array(p.as_vector()), np.array([cfg.sim_dt])
    if sim.actuator.mode == "force":
        return [x, sim_plant(p, 0.0).hold_force, np.zeros(3), params, dt]
    z = np.concatenate([x, np.zeros(model.N_INPUTS)])
    v_sp, noise = np.full(model.N_INPUTS, 0.01), np.zeros(model.N_INPUTS)
    return [z, v_sp, noise, np.zeros(3), params, drive_vector(sim.actuator), dt]


def time_function(function, args: list[np.ndarray], calls: int) -> list[float]:
    """Each call's time of ``function`` evaluated in place through its buffer, s."""
    buffer, evaluate = function.buffer()
    for i, array in enumerate(args):
        buffer.set_arg(i, memoryview(array))
    outs = [np.zeros(function.size1_out(i)) for i in range(function.n_out())]
    for i, out in enumerate(outs):
        buffer.set_res(i, memoryview(out))
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        evaluate()
        times.append(time.perf_counter() - start)
    return times[calls // 10 :]


def _force_law(cfg: Config):
    """x (10,) -> u (3,) N: an LQR about the upright or hanging rest (force mode)."""
    plant = Plant(cfg.truth)
    Ad, Bd = plant.discretize(cfg.sim_dt)
    Q, R = 10.0 * np.eye(10), 0.01 * np.eye(3)
    P = solve_discrete_are(Ad, Bd, Q, R)
    K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    u_eq = plant.equilibrium()[1]
    return lambda x: u_eq - K @ x


def time_simulator(path: str, steps: int) -> tuple[list[float], str]:
    """Each ``Simulator.step``'s time, s, on ``path``'s config, and its integrator."""
    cfg = load_config(path)
    sim = Simulator(cfg.truth, cfg.rig_sim, cfg.sim_dt, cfg.sim_sensors)
    if cfg.rig_sim.actuator.mode == "force":
        law = _force_law(cfg)
    else:
        hold = np.zeros(model.N_INPUTS)
        law = lambda x: hold  # noqa: E731
    sim.push([0.01, 0.005, 0.0])
    times = []
    for _ in range(steps):
        u = law(sim.state)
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
        kind, substeps, mode = kind_of(cfg.truth), cfg.sim.substeps, cfg.sim.actuator.mode
        inputs = step_inputs(cfg)
        function, backend = step_function(kind, substeps, mode)
        forms = {"CasADi": casadi_step(kind, substeps, mode)}
        if backend == "compiled":
            forms = {"compiled": function, **forms}
        for form, f in forms.items():
            times = time_function(f, inputs, args.steps)
            print(f"{path}: step function ({mode} mode), {form}: {spread(times)}")
        times, integrator = time_simulator(path, args.steps)
        print(f"{path}: Simulator.step with sensors ({integrator}): {spread(times)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
