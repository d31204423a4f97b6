"""The metrics of a recorded run, and their terminal summary (pure: a recording in).

Everything is computed from the recording (:mod:`antisway.recording`), so the report
of a run's ``recording.mcap`` reproduces its ``metrics.json``. Times in the metrics are
scenario times, s (sim time minus the run's start ``t0``; 0 in lockstep). The metrics:

- ``max_sway_deg`` — peak sway angle, ``asin(sqrt(x_AB²+y_AB²)/l)`` of the simulated
  plant's l (a hoisting crane's: the rope's length at each step); ``residual_sway_deg`` —
  its peak over the last second.
- ``settle_time_s`` — from the last target (or push, if later) until the end-effector
  (a hoisting crane's load) stays within ``position_tolerance_m`` of the last target with
  the sway below ``residual_sway_deg``; None if it never does. Needs the scenario.
  Positions are compared in the target frame (antisway/rig.py).
- ``rope_length_m`` — a hoisting crane's only: the simulated rope's ``min`` and ``max``, m.
- ``reference_duration_s`` — the Ruckig reference's duration of the last move, replanned
  with the controller's own :class:`controller.Reference` from the recorded targets.
- ``tracking_rmse_m`` — RMS distance of the end-effector (the load) from each ``reference``
  sample.
- ``max_force_n`` — per axis, the largest |commanded force|, N; with drives in speed
  mode (``controller.drive.mode``) None, and ``max_speed_setpoint_m_s`` the largest
  |speed setpoint| per axis, m/s, instead; ``force_limit_violations`` — commands outside
  controller.limits.force_min/max (N, or m/s in speed mode).
- ``loop_latency_us`` — the loop's round trip: the sim's put of a state → its receipt
  of the command answering it, as the sim measured them (``status.round_trips_us``);
  a recording without them (no sim node) falls back to a state's arrival → its
  command's arrival in the recording process (log times), which adds the recorder's
  own wake-ups; ``loop_latency_source`` says which (``sim`` or ``recording``).
  ``deadline_misses`` — commands whose round trip exceeded controller.dt.
- ``solve_time_us`` — OSQP's solve time: per step if the commands carry it, else from the
  controller's status percentiles (``source`` says which; ``max`` is then the largest p99).

With the scenario (runs store it as metadata) ``passed`` and ``failed`` (the names of the
failed criteria) are set; a plain ``antisway record`` has ``passed: null``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from antisway.metrics import peak_force, residual_sway, settle_time, spread
from antisway.recording import Recording
from antisway.rig import rig_of
from controller import TargetError, build_reference, plan_start
from controller.plant_models import plant_model
from model import NX

#: Metrics that depend only on the plant's and controller's computations: equal for
#: equal lockstep runs and between a run's metrics.json and its report.
DETERMINISTIC = (
    "scenario",
    "passed",
    "failed",
    "fell",
    "fault",
    "steps",
    "max_sway_deg",
    "residual_sway_deg",
    "settle_time_s",
    "final_position_error_m",
    "reference_duration_s",
    "tracking_rmse_m",
    "max_force_n",
    "max_speed_setpoint_m_s",
    "force_limit_violations",
    "laws",
    "targets_rejected",
)


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p99": None, "max": None}
    return spread(values)._asdict()


def _round(value: Any) -> Any:
    """Floats to 6 significant digits, so the JSON reads well and compares stably."""
    if isinstance(value, float):
        return float(f"{value:.6g}") if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _round(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_round(v) for v in value]
    return value


class RunSeries:
    """The recording's arrays on the scenario's time window."""

    def __init__(self, rec: Recording) -> None:
        cfg = rec.config
        self.cfg = cfg
        self.scenario = rec.metadata.get("scenario")
        run = rec.metadata.get("run", {})
        self.t0 = float(run.get("t0", 0.0))
        states, truths = {}, {}
        for log, m in rec.messages.get("state", []):
            states.setdefault(m.seq, (log, m))
        for _, m in rec.messages.get("truth", []):
            truths.setdefault(m.seq, m)
        ordered = [states[k] for k in sorted(states) if k in truths]
        if self.scenario is not None:
            end = self.t0 + self.scenario["duration_s"] + 1e-9
            ordered = [(log, m) for log, m in ordered if self.t0 - 1e-9 <= m.t <= end]
        self.state_log = {m.seq: log for log, m in ordered}
        self.t = np.array([m.t - self.t0 for _, m in ordered])
        self.x = np.array([truths[m.seq].x for _, m in ordered]).reshape(-1, NX)  # the truth
        self.faults = [m.fault for _, m in ordered if m.fault]
        self.rig = rig_of(cfg.truth)
        self.sway_deg = self.rig.sway_deg(self.x)
        # in the target frame, as the targets and the reference are
        self.pivot = self.rig.from_controller(self.rig.pivot(self.x))
        self.sphere = self.rig.from_controller(self.rig.load(self.x))
        self.tracked = self.rig.from_controller(self.rig.tracked(self.x))
        seqs = set(self.state_log)
        cmds = {}
        for log, m in rec.messages.get("cmd", []):
            if m.seq in seqs:
                cmds.setdefault(m.seq, (log, m))
        self.cmds = [cmds[k] for k in sorted(cmds)]
        self.cmd_t = np.array([m.t - self.t0 for _, m in self.cmds])
        self.u = np.array([m.u for _, m in self.cmds]).reshape(-1, 3)
        t_end = self.t[-1] + self.t0 if len(self.t) else math.inf
        self.references = [
            m for _, m in rec.messages.get("reference", []) if self.t0 - 1e-9 <= m.t <= t_end
        ]
        self.targets = [m for _, m in rec.messages.get("target", []) if m.t <= t_end]
        self.status = [
            m for _, m in rec.messages.get("status", []) if getattr(m, "node", "") == "controller"
        ]
        # The sim's round trips of the statuses that cover the run's states (a status
        # reports the period before its t).
        sims = [m for _, m in rec.messages.get("status", []) if getattr(m, "node", "") == "sim"]
        period = 1.0 / cfg.sim.status_hz
        self.round_trips_us = [
            rt for m in sims if self.t0 < m.t <= t_end + period for rt in m.round_trips_us
        ]
        self.events = [m for _, m in rec.messages.get("events", [])]


def compute_metrics(rec: Recording) -> dict[str, Any]:
    """The metrics of recording ``rec`` (see the module docstring), JSON-able."""
    s = RunSeries(rec)
    cfg = s.cfg
    scenario = s.scenario
    out: dict[str, Any] = {"scenario": scenario and scenario["name"]}
    out["mode"] = cfg.sim.mode
    out["steps"] = len(s.t)
    out["duration_s"] = float(s.t[-1]) if len(s.t) else 0.0
    out["fell"] = any(f == "fall" for f in s.faults)
    out["fault"] = s.faults[0] if s.faults else None
    out["max_sway_deg"] = float(s.sway_deg.max()) if len(s.t) else None
    out["residual_sway_deg"] = residual_sway(s.t, s.sway_deg, s.t[-1] - 1.0) if len(s.t) else None

    target, t_from = _last_target(s, scenario)
    criteria = scenario["pass"] if scenario else None
    out["settle_from_s"] = t_from
    out["settle_time_s"] = _settle_time(s, target, t_from, criteria)
    out["final_position_error_m"] = (
        float(np.linalg.norm(s.tracked[-1] - target)) if len(s.t) and target is not None else None
    )
    if s.rig.has_rope:
        rope = s.rig.length(s.x)
        out["rope_length_m"] = {
            "min": float(rope.min()) if len(s.t) else None,
            "max": float(rope.max()) if len(s.t) else None,
        }
    out["reference_duration_s"] = _reference_duration(s)
    out["tracking_rmse_m"] = _tracking_rmse(s)

    limits = cfg.controller.limits
    peak = peak_force(s.u).tolist() if len(s.u) else None
    speed = cfg.controller.drive.mode == "speed"
    out["max_force_n"] = None if speed else peak
    out["max_speed_setpoint_m_s"] = peak if speed else None
    if len(s.u):
        low = s.u < np.asarray(limits.force_min) - 1e-6
        high = s.u > np.asarray(limits.force_max) + 1e-6
        out["force_limit_violations"] = int(np.any(low | high, axis=1).sum())
    else:
        out["force_limit_violations"] = 0
    laws: dict[str, int] = {}
    for _, m in s.cmds:
        laws[m.law] = laws.get(m.law, 0) + 1
    out["laws"] = laws

    latency = s.round_trips_us or [(log - s.state_log[m.seq]) / 1e3 for log, m in s.cmds]
    out["loop_latency_us"] = _stats(latency)
    out["loop_latency_source"] = "sim" if s.round_trips_us else "recording"
    out["deadline_misses"] = int(sum(v > cfg.controller.dt * 1e6 for v in latency))
    out["solve_time_us"] = _solve_times(s)
    out["targets_rejected"] = sum(e.kind == "target_rejected" for e in s.events)
    out["events"] = {}
    for e in s.events:
        out["events"][e.kind] = out["events"].get(e.kind, 0) + 1

    if criteria is not None:
        out["criteria"] = criteria
        failed = _failed(out, criteria, scenario, cfg.sim_dt)
        out["passed"], out["failed"] = not failed, failed
    else:
        out["passed"], out["failed"] = None, []
    return _round(out)


def _last_target(s: RunSeries, scenario: dict | None) -> tuple[np.ndarray | None, float | None]:
    """The last target's position (the start position if none) and the settling start:
    the last target's or push's scenario time, whichever is later."""
    if not len(s.t):
        return None, None
    moves = (
        scenario["targets"]
        if scenario
        else [{"t": m.t - s.t0, "position": m.position} for m in s.targets]
    )
    target = np.asarray(moves[-1]["position"]) if moves else s.tracked[0]
    t_from = moves[-1]["t"] if moves else 0.0
    if scenario:
        pushes = [d["t"] for d in scenario["disturbances"] if d["kind"] == "push"]
        t_from = max([t_from, *pushes])
    return target, float(t_from)


def _settle_time(s: RunSeries, target, t_from, criteria: dict | None) -> float | None:
    if criteria is None or target is None:
        return None
    return settle_time(
        s.t,
        s.tracked,
        s.sway_deg,
        target,
        t_from,
        criteria["position_tolerance_m"],
        criteria["residual_sway_deg"],
    )


def _reference_duration(s: RunSeries) -> float | None:
    """The last move's reference duration, replanned as the controller does: from rest
    at the first state, each recorded target at its ``t`` (the state it was sent on)."""
    if not s.targets or not len(s.t):
        return None
    settings = s.cfg.controller
    plant = plant_model(s.cfg.plant, settings.drive)  # the controller's, with its drives
    reference = build_reference(plant, settings)  # no controller needed
    reference.reset(s.t[0] + s.t0, *plan_start(plant, settings, s.x[0]))
    duration = None
    for m in s.targets:
        try:
            limits = m.limits(settings.reference)
            position = s.rig.to_controller(m.position)
            duration = reference.set_target(max(m.t, s.t[0] + s.t0), position, limits)
        except (TargetError, ValueError):
            duration = None
    return duration


def _tracking_rmse(s: RunSeries) -> float | None:
    index = {round(t * 1e6): i for i, t in enumerate(s.t)}
    errors = []
    for m in s.references:
        i = index.get(round((m.t - s.t0) * 1e6))
        if i is not None:
            errors.append(np.linalg.norm(s.tracked[i] - np.asarray(m.position)))
    return float(np.sqrt(np.mean(np.square(errors)))) if errors else None


def _solve_times(s: RunSeries) -> dict[str, Any]:
    per_step = [getattr(m, "solve_time_us", None) for _, m in s.cmds]
    if per_step and all(v is not None for v in per_step):
        return {**_stats(per_step), "source": "cmd"}
    medians = [m.solve_time_us.median for m in s.status if m.solve_time_us]
    p99s = [m.solve_time_us.p99 for m in s.status if m.solve_time_us]
    if not medians:
        return {"median": None, "p99": None, "max": None, "source": "none"}
    return {
        "median": float(np.median(medians)),
        "p99": float(np.percentile(p99s, 99)),
        "max": float(max(p99s)),
        "source": "status",
    }


def _failed(m: dict, criteria: dict, scenario: dict, dt: float) -> list[str]:
    failed = []
    if m["fell"]:
        failed.append("fell")
    if m["steps"] == 0 or m["duration_s"] < scenario["duration_s"] - dt:
        failed.append("incomplete")
    for key in ("max_sway_deg", "residual_sway_deg", "settle_time_s", "tracking_rmse_m"):
        bound = criteria.get(key)
        if bound is not None and (m[key] is None or m[key] > bound):
            failed.append(key)
    if m["force_limit_violations"]:
        failed.append("force_limit_violations")
    if m["targets_rejected"]:
        failed.append("targets_rejected")
    return failed


def summary(metrics: dict) -> str:
    """A table of the main metrics, for the terminal."""
    criteria = metrics.get("criteria") or {}
    failed = set(metrics.get("failed") or [])

    def row(name: str, value: Any, unit: str = "", bound: str = "") -> str:
        shown = "-" if value is None else (f"{value:.4g}" if isinstance(value, float) else value)
        mark = "FAIL" if name in failed else ("ok" if bound else "")
        return f"  {name:<24} {shown!s:>12} {unit:<4} {bound:<12} {mark}"

    def limit(key: str) -> str:
        return f"<= {criteria[key]:g}" if criteria.get(key) is not None else ""

    lat, solve = metrics["loop_latency_us"], metrics["solve_time_us"]
    lines = [
        f"scenario {metrics['scenario']} ({metrics['mode']}): "
        + {True: "PASSED", False: "FAILED", None: "no criteria"}[metrics["passed"]],
        row("fell", str(metrics["fell"]).lower(), "", "false" if criteria else ""),
        row("max_sway_deg", metrics["max_sway_deg"], "°", limit("max_sway_deg")),
        row("residual_sway_deg", metrics["residual_sway_deg"], "°", limit("residual_sway_deg")),
        row("settle_time_s", metrics["settle_time_s"], "s", limit("settle_time_s")),
        row("reference_duration_s", metrics["reference_duration_s"], "s"),
        row("final_position_error_m", metrics["final_position_error_m"], "m"),
        *_rope_rows(metrics, row),
        row("tracking_rmse_m", metrics["tracking_rmse_m"], "m", limit("tracking_rmse_m")),
        _peak_row(metrics, row),
        row(
            "force_limit_violations", metrics["force_limit_violations"], "", "0" if criteria else ""
        ),
        row("solve_time_us med/p99", _pair(solve), "µs", solve["source"]),
        row("loop_latency_us med/p99", _pair(lat), "µs"),
        row("deadline_misses", metrics["deadline_misses"], ""),
    ]
    if failed:
        lines.append("failed: " + ", ".join(sorted(failed)))
    return "\n".join(lines)


def _rope_rows(metrics: dict, row) -> list[str]:
    """The summary's row of ``rope_length_m`` (a hoisting crane's run), or none."""
    rope = metrics.get("rope_length_m")
    if rope is None or rope["min"] is None:
        return []
    return [row("rope_length_m min/max", f"{rope['min']:.3g}/{rope['max']:.3g}", "m")]


def _peak_row(metrics: dict, row) -> str:
    """The summary's row of the commands' peaks: forces, N, or speed setpoints, m/s."""
    speed = metrics.get("max_speed_setpoint_m_s")
    key, peak, unit = (
        ("max_force_n", metrics["max_force_n"], "N")
        if speed is None
        else ("max_speed_setpoint_m_s", speed, "m/s")
    )
    return row(key, " ".join(f"{v:.{1 if speed is None else 3}f}" for v in peak or []), unit)


def _pair(stats: dict) -> str:
    if stats["median"] is None:
        return "-"
    return f"{stats['median']:.0f}/{stats['p99']:.0f}"
