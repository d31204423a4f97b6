"""The report's plots of a recorded run (matplotlib, Agg): one PNG per view.

Positions are in the target frame (antisway/rig.py), as the targets and the reference
are; a hoisting crane's run also gets ``rope_length.png``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from antisway.recording import Recording
from antisway.run_metrics import RunSeries

#: The smallest y span of each plot's axes (its unit): a flat series (a move along x
#: leaves y at 0 ± 1e-15 m) is drawn at this scale, not at its rounding noise's.
MIN_SPAN = {"position": 0.01, "sway": 1.0, "forces": 1.0, "disturbance": 0.1}


def keep_span(ax, span: float) -> None:
    """Widen ``ax``'s y limits to at least ``span`` about their middle."""
    low, high = ax.get_ylim()
    if high - low < span:
        middle = (low + high) / 2
        ax.set_ylim(middle - span / 2, middle + span / 2)


def make_plots(rec: Recording, metrics: dict, out_dir: Path) -> list[Path]:
    """PNG plots of ``rec`` into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = RunSeries(rec)
    cfg = s.cfg
    limits = cfg.controller.limits
    paths = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        path = out_dir / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)

    ref_t = np.array([m.t - s.t0 for m in s.references])
    ref_p = np.array([m.position for m in s.references]).reshape(-1, 3)
    tracked = s.rig.tracked_name
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    for i, (ax, axis) in enumerate(zip(axes, "xyz", strict=True)):
        ax.plot(s.t, s.tracked[:, i], label=tracked)
        ax.plot(ref_t, ref_p[:, i], "--", label="reference")
        ax.set_ylabel(f"{axis}, m")
        ax.grid(True, alpha=0.3)
        keep_span(ax, MIN_SPAN["position"])
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("t, s")
    axes[0].set_title(f"{tracked[0].upper()}{tracked[1:]} position vs reference")
    save(fig, "position.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(s.t, s.sway_deg, label="sway")
    ax.axhline(limits.sway_deg, color="r", ls="--", label="controller.limits.sway_deg")
    criteria = metrics.get("criteria") or {}
    if criteria:
        ax.axhline(criteria["max_sway_deg"], color="orange", ls=":", label="pass: max_sway_deg")
    ax.set_xlabel("t, s")
    ax.set_ylabel("sway, °")
    keep_span(ax, MIN_SPAN["sway"])
    ax.set_title("Sway angle")
    ax.legend(loc="best")
    ax.grid(True, alpha=0.3)
    save(fig, "sway.png")

    speeds = cfg.controller.drive.mode == "speed"  # the commands are setpoints, m/s
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    for i, (ax, axis) in enumerate(zip(axes, "xyz", strict=True)):
        ax.plot(s.cmd_t, s.u[:, i], label="command")
        ax.axhline(limits.force_min[i], color="r", ls="--", label="limits")
        ax.axhline(limits.force_max[i], color="r", ls="--")
        ax.set_ylabel(f"u_{axis}, {'m/s' if speeds else 'N'}")
        ax.grid(True, alpha=0.3)
        keep_span(ax, MIN_SPAN["forces"])
    axes[0].legend(loc="best")
    axes[-1].set_xlabel("t, s")
    axes[0].set_title("Commanded speed setpoint" if speeds else "Commanded force")
    save(fig, "forces.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    latency = [(log - s.state_log[m.seq]) / 1e3 for log, m in s.cmds]
    ax.plot(s.cmd_t, latency, ".", ms=2, label="loop latency (state → cmd)")
    per_step = [getattr(m, "solve_time_us", None) for _, m in s.cmds]
    if per_step and all(v is not None for v in per_step):
        ax.plot(s.cmd_t, per_step, ".", ms=2, label="OSQP solve time")
    else:
        st = [(m.t - s.t0, m.solve_time_us) for m in s.status if m.solve_time_us]
        if st:
            ax.plot([a for a, _ in st], [b.median for _, b in st], "o-", label="solve median")
            ax.plot([a for a, _ in st], [b.p99 for _, b in st], "s-", label="solve p99")
    ax.axhline(cfg.controller.dt * 1e6, color="r", ls="--", label="controller.dt")
    ax.set_yscale("log")
    ax.set_xlabel("t, s")
    ax.set_ylabel("µs")
    ax.set_title("Solver time and loop latency per step")
    ax.legend(loc="best")
    ax.grid(True, alpha=0.3)
    save(fig, "timing.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    d_t = [m.t - s.t0 for m in s.status]
    d = np.array([m.disturbance for m in s.status]).reshape(-1, 5)
    names = ("d_u x (end-effector)", "d_u y", "d_u z", "d_s x (sphere)", "d_s y")
    for i, name in enumerate(names):
        ax.plot(d_t, d[:, i], marker=".", ms=3, ls="-" if i < 3 else "--", label=name)
    ax.set_xlabel("t, s")
    ax.set_ylabel("N")
    keep_span(ax, MIN_SPAN["disturbance"])
    ax.set_title("Estimated disturbances (controller status)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    save(fig, "disturbance.png")

    if s.rig.has_rope:
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(s.t, s.rig.length(s.x), label="rope length L")
        for name in ("length_min", "length_max"):
            ax.axhline(getattr(cfg.truth, name), color="r", ls="--", label=f"plant.{name}")
        ax.set_xlabel("t, s")
        ax.set_ylabel("L, m")
        keep_span(ax, MIN_SPAN["position"])
        ax.set_title("Rope length (the sim's truth)")
        ax.legend(loc="best")
        ax.grid(True, alpha=0.3)
        save(fig, "rope_length.png")

    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(s.pivot[:, 0], s.pivot[:, 1], label=s.rig.pivot_name)
    ax.plot(s.sphere[:, 0], s.sphere[:, 1], label=s.rig.load_name)
    for m in s.targets:
        ax.plot(m.position[0], m.position[1], "kx")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x, m")
    ax.set_ylabel("y, m")
    ax.set_title("Path from above (x marks targets)")
    ax.legend(loc="best")
    ax.grid(True, alpha=0.3)
    save(fig, "path_xy.png")
    return paths
