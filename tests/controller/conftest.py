"""A closed loop of the controller library and the simulator library, no Zenoh."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from antisway.config import Config, load_config
from controller import AntiSwayController
from sim import Simulator

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class Trace:
    """What a closed-loop run did, one row per control step."""

    t: np.ndarray  # (n,) s
    x: np.ndarray  # (n, 10) state before each step
    u: np.ndarray  # (n, 3) N
    laws: list[str]
    iterations: np.ndarray
    sway_deg: np.ndarray  # (n,) after each step
    reference_end: float  # s
    final: np.ndarray  # (10,) last state


def sway_deg(x: np.ndarray, l: float) -> np.ndarray:  # noqa: E741
    x = np.atleast_2d(x)
    return np.degrees(np.arcsin(np.hypot(x[:, 6], x[:, 7]) / l))


def initial_state(cfg: Config, tilt_deg: float = 0.0) -> tuple[float, ...]:
    x0 = np.zeros(10)
    x0[6] = cfg.plant.l * np.sin(np.radians(tilt_deg))
    return tuple(x0)


def run_loop(
    cfg: Config,
    target,
    duration: float,
    tilt_deg: float = 0.0,
    controller=None,
    law=None,
    on_step=None,
    measured: bool = False,
) -> Trace:
    """Run ``controller`` (default: a new AntiSwayController) against the nonlinear sim.

    ``law(t, x, ctl) -> u`` replaces the controller's force if given; ``on_step(k, ctl)``
    is called before each step (for re-tuning mid-run). ``measured``: the controller
    sees the sim's noisy measurement; the trace keeps the true state.
    """
    sim_settings = replace(cfg.sim, initial_state=initial_state(cfg, tilt_deg))
    simulator = Simulator(cfg.truth, sim_settings, cfg.controller.dt)
    ctl = controller or AntiSwayController(cfg.plant, cfg.controller)
    ctl.set_target(target)
    n = round(duration / cfg.controller.dt)
    ts, xs, us, laws, iters, sways = [], [], [], [], [], []
    for k in range(n):
        if on_step is not None:
            on_step(k, ctl)
        t, x = simulator.t, simulator.state
        u = ctl.step(t, simulator.measure() if measured else x)
        if law is not None:
            u = law(t, x, ctl)
        simulator.step(u)
        assert simulator.fault is None, simulator.fault
        ts.append(t)
        xs.append(x)
        us.append(u)
        laws.append(ctl.stats.law)
        iters.append(ctl.stats.iterations)
        sways.append(sway_deg(simulator.state, cfg.truth.l)[0])
    return Trace(
        np.array(ts),
        np.array(xs),
        np.array(us),
        laws,
        np.array(iters),
        np.array(sways),
        ctl.reference.end_time(),
        simulator.state,
    )


#: No wall-clock limit on OSQP: the loop's outcome depends on iterations only, not on load.
DETERMINISTIC = ["controller.solver.time_limit_fraction=null"]


def config(name: str, overrides=()) -> Config:
    return load_config(ROOT / "config" / name, [*DETERMINISTIC, *overrides])


@pytest.fixture(scope="session")
def inverted() -> Config:
    return config("default.yaml")


@pytest.fixture(scope="session")
def hanging() -> Config:
    return config("hanging.yaml")
