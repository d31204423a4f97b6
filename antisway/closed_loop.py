"""The closed loop of a control law and the nonlinear simulator, in process: no Zenoh, no files.

One runner for the tests, the speed benchmark and the control-quality benchmark:
:func:`run_loop` steps a control law against ``sim.Simulator`` (the truth ``cfg.truth``
with ``cfg.sim``'s actuator, disturbances and noise, and the sensors ``cfg.sim_sensors``),
one simulator step per control period ``cfg.controller.dt`` (lockstep; ``sim.rate_hz`` is
not used), and returns a :class:`Trace` with one row per control step.

A control law is anything with ``set_target(position, limits=None, t=None)``,
``step(t, samples) -> u (3,)`` (the samples the sensors delivered) and
``reference.end_time()``: ``controller.AntiSwayController``
and the benchmark's baselines (bench/shaping.py, bench/quality.py). When the law has
``stats`` (our controller's :class:`controller.StepStats`), its law name, OSQP
iterations and solve time go into the trace.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from antisway.config import Config
from antisway.rig import Rig, rig_of
from controller import AntiSwayController, ReferenceLimits
from sim import Fault, Simulator


@dataclass(frozen=True)
class Target:
    """A target the loop sets at time ``t`` s: ``position`` (3,) m, optional per-move limits."""

    t: float
    position: tuple[float, float, float]
    limits: ReferenceLimits | None = None


@dataclass
class Trace:
    """What a closed-loop run did, one row per control step k at t[k] = k·dt.

    Attributes:
        t: (n,) s, the step's time.
        x: (n, 10) the true state at t (before the step).
        u: (n, 3) N, the force commanded at t (held over the step).
        laws: (n,) the law's ``stats.law`` ("mpc", "shifted", "lqr"; "" without stats).
        iterations: (n,) OSQP iterations (0 without stats).
        solve_time_us: (n,) OSQP's own run time, µs (NaN without stats).
        step_ns: (n,) wall time of ``law.step(t, x)``, ns (``time.perf_counter_ns``).
        sim_ns: (n,) wall time of ``Simulator.step``, ns.
        reference_end: when the law's last reference reaches its target, s.
        final: (10,) the true state after the last step.
        fault: the simulator's fault, if one ended the run (its step is the last row).
        rig: the simulated plant as the shell reads it (antisway.rig), for :attr:`sway_deg`.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    laws: list[str]
    iterations: np.ndarray
    solve_time_us: np.ndarray
    step_ns: np.ndarray
    sim_ns: np.ndarray
    reference_end: float
    final: np.ndarray
    fault: Fault | None
    rig: Rig

    @property
    def sway_deg(self) -> np.ndarray:
        """(n,) the true sway angle at t, degrees."""
        return self.rig.sway_deg(self.x)


class ClosedLoopFault(RuntimeError):
    """The simulated plant faulted (fell, left the domain) in a run that did not allow it."""


def tilted_state(cfg: Config, tilt_deg: float, axis: str = "x") -> np.ndarray:
    """A state (10,) at rest at the origin (a hoisting crane's on its start's rope) with the
    simulated pole tilted by ``tilt_deg`` degrees, its sphere offset along ``axis`` ("x":
    x_AB, a tilt about y; "y": y_AB)."""
    rig = rig_of(cfg.truth)
    x0 = rig.start_state()
    x0[{"x": 6, "y": 7}[axis]] = np.linalg.norm(rig.rest_pole()) * math.sin(math.radians(tilt_deg))
    return x0


def new_controller(cfg: Config) -> AntiSwayController:
    """The controller of ``cfg``: its plant model, settings and sensors' datasheet."""
    return AntiSwayController(cfg.plant, cfg.controller, cfg.sensors)


def timed_targets(targets) -> list[Target]:
    """``targets`` as a time-sorted list: one position (3,) (set at t = 0), or a sequence
    of :class:`Target` or (t, position) / (t, position, limits) tuples."""
    if len(targets) == 3 and all(isinstance(v, int | float | np.number) for v in targets):
        return [Target(0.0, tuple(float(v) for v in targets))]
    out = [tg if isinstance(tg, Target) else Target(*tg) for tg in targets]
    return sorted(out, key=lambda tg: tg.t)


def run_loop(
    cfg: Config,
    targets,
    duration: float,
    *,
    controller: Any = None,
    x0=None,
    law: Callable[[float, np.ndarray, Any], np.ndarray] | None = None,
    on_step: Callable[[int, Any], None] | None = None,
    after_step: Callable[[int, float, Any], None] | None = None,
    allow_fault: bool = False,
) -> Trace:
    """Run ``controller`` against the nonlinear simulator for ``duration`` s.

    Args:
        cfg: the configuration: ``cfg.truth`` and ``cfg.sim`` make the simulator,
            ``cfg.controller.dt`` is the step.
        targets: a position (3,) m, or timed targets (see :func:`timed_targets`), in the
            controller's world frame (the library's; a hoisting crane's load at z = −L);
            each is set on the first step at or after its time, before the law steps
            (those at t = 0 before the first step).
        duration: simulated time, s (round(duration / dt) steps).
        controller: the control law (default: a new ``AntiSwayController`` on
            ``cfg.plant``, ``cfg.controller`` and ``cfg.sensors``).
        x0: the initial state (10,) (default: ``cfg.sim.initial_state``).
        law: ``law(t, x, controller) -> u`` replaces the controller's force after it
            stepped (x the true state), e.g. a PD on the controller's reference.
        on_step: ``on_step(k, controller)`` before each step (re-tune, retarget).
        after_step: ``after_step(k, t, controller)`` after each step, off the step's
            clock: e.g. apply a re-tune the controller prepared from what it saw.
        allow_fault: a fault ends the run and is recorded; otherwise it raises.

    Raises:
        ClosedLoopFault: the plant faulted and ``allow_fault`` is False.
    """
    dt = cfg.controller.dt
    sim_settings = cfg.rig_sim  # the rig's end stops, as the sim node has them
    if x0 is not None:
        sim_settings = replace(sim_settings, initial_state=tuple(map(float, x0)))
    simulator = Simulator(cfg.truth, sim_settings, dt, cfg.sim_sensors)
    ctl = controller if controller is not None else new_controller(cfg)
    pending = timed_targets(targets)
    while pending and pending[0].t <= 1e-9:
        tg = pending.pop(0)
        ctl.set_target(tg.position, tg.limits)
    n = round(duration / dt)
    t_ = np.zeros(n)
    x_ = np.zeros((n, 10))
    u_ = np.zeros((n, 3))
    iters = np.zeros(n, dtype=int)
    solve = np.full(n, np.nan)
    step_ns = np.zeros(n, dtype=np.int64)
    sim_ns = np.zeros(n, dtype=np.int64)
    laws: list[str] = []
    clock = time.perf_counter_ns
    rows = n
    for k in range(n):
        t, x = simulator.t, simulator.state
        while pending and pending[0].t <= t + 1e-9:
            tg = pending.pop(0)
            ctl.set_target(tg.position, tg.limits, t=t)
        if on_step is not None:
            on_step(k, ctl)
        t0 = clock()
        u = ctl.step(t, simulator.measure())
        step_ns[k] = clock() - t0
        if law is not None:
            u = law(t, x, ctl)
        t0 = clock()
        simulator.step(u)
        sim_ns[k] = clock() - t0
        t_[k], x_[k], u_[k] = t, x, u
        stats = getattr(ctl, "stats", None)
        if stats is not None:
            laws.append(stats.law)
            iters[k] = stats.iterations
            solve[k] = stats.solve_time_us
        else:
            laws.append("")
        if after_step is not None:
            after_step(k, t, ctl)
        if simulator.fault is not None:
            if not allow_fault:
                raise ClosedLoopFault(simulator.fault.reason)
            rows = k + 1
            break
    cut = slice(0, rows)
    return Trace(
        t=t_[cut],
        x=x_[cut],
        u=u_[cut],
        laws=laws,
        iterations=iters[cut],
        solve_time_us=solve[cut],
        step_ns=step_ns[cut],
        sim_ns=sim_ns[cut],
        reference_end=float(ctl.reference.end_time()),
        final=simulator.state,
        fault=simulator.fault,
        rig=rig_of(cfg.truth),
    )


__all__ = [
    "ClosedLoopFault",
    "Target",
    "Trace",
    "new_controller",
    "run_loop",
    "tilted_state",
    "timed_targets",
]
