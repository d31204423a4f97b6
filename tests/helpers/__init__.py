"""Shared test helpers: the shipped configurations, loaded deterministically."""

from __future__ import annotations

from pathlib import Path

from antisway.config import Config, load_config
from antisway.messages import State, sample_message

ROOT = Path(__file__).resolve().parents[2]

#: No wall-clock limit on OSQP: the loop's outcome depends on iterations only, not on load.
DETERMINISTIC = ["controller.solver.time_limit_fraction=null"]


def config(name: str, overrides=()) -> Config:
    """config/<name> with the deterministic solver and ``overrides`` (KEY.PATH=VALUE)."""
    return load_config(ROOT / "config" / name, [*DETERMINISTIC, *overrides])


#: OSQP settings for a reference solution (the peers' tests compare solvers with it).
OSQP_TIGHT = dict(verbose=False, eps_abs=1e-9, eps_rel=1e-9, max_iter=100000, polishing=True)


def state_message(sim, seq: int | None = None) -> State:
    """The ``state`` message a sim node would publish now: its sensors' samples."""
    samples = [sample_message(s) for s in sim.measure()]
    return State(seq=sim.k if seq is None else seq, t=sim.t, samples=samples)
