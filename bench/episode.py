"""The benchmark's closed-loop episode: the move every MPC runs, and its outcome.

Shared by the speed benchmark (bench/run.py) and the code-generation experiment
(bench/codegen.py); a module of its own so that neither imports the other.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from antisway.closed_loop import Trace, run_loop, tilted_state
from antisway.config import Config
from model import POS, sway_deg

CONFIG = "config/default.yaml"
TARGET = (0.5, 0.0, 0.0)  # m
TILT_DEG = 5.0
EPISODE_S = 3.0


def us(ns) -> np.ndarray:
    """Nanoseconds as microseconds, a float array."""
    return np.asarray(ns, dtype=float) / 1e3


def start_state(cfg: Config) -> np.ndarray:
    return tilted_state(cfg, TILT_DEG, "y")  # y_AB: a tilt about the x axis


@dataclasses.dataclass
class Episode:
    """One closed-loop run (antisway.closed_loop): its trace and what the law measured."""

    trace: Trace
    extra: dict

    def outcome(self, cfg: Config) -> tuple[float, float, float, int, str | None]:
        """(max sway °, final error mm, final sway °, steps at a force limit, fault kind)."""
        tr = self.trace
        lim = cfg.controller.limits
        after = np.vstack([tr.x[1:], tr.final])  # the states after each step
        saturated = np.any(tr.u <= np.asarray(lim.force_min) + 1e-9, axis=1).sum()
        saturated += np.any(tr.u >= np.asarray(lim.force_max) - 1e-9, axis=1).sum()
        return (
            float(sway_deg(after, cfg.plant.l).max()),
            1e3 * float(np.linalg.norm(tr.final[POS] - np.asarray(TARGET))),
            float(sway_deg(tr.final, cfg.plant.l)),
            int(saturated),
            None if tr.fault is None else tr.fault.kind,
        )


def run_episode(cfg: Config, make_law) -> Episode:
    """Run the move with the law ``make_law()`` returns: (controller, after_step, extra)."""
    ctl, after_step, extra = make_law()
    trace = run_loop(
        cfg,
        TARGET,
        EPISODE_S,
        controller=ctl,
        x0=start_state(cfg),
        after_step=after_step,
        allow_fault=True,
    )
    return Episode(trace, extra)
