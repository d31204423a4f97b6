"""``antisway report FILE.mcap [--out DIR]``: metrics.json and the plots of a recording.

The metrics are :mod:`antisway.run_metrics` (their definitions are there), the plots
:mod:`antisway.plots`; the report of a run's ``recording.mcap`` reproduces its
``metrics.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from antisway.plots import make_plots
from antisway.recording import Recording, read_recording
from antisway.run_metrics import compute_metrics, summary


def write_report(rec: Recording, out_dir: Path, plots: bool = True) -> dict:
    """metrics.json and (``plots``) the plots into ``out_dir``; returns the metrics."""
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = compute_metrics(rec)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    if plots:
        make_plots(rec, metrics, out_dir)
    return metrics


def main(recording_path: Path, out_dir: Path | None) -> int:
    """``antisway report``: 0 if the run passed (or has no criteria), 1 if it failed,
    2 for a file that is not a recording."""
    try:
        rec = read_recording(recording_path)
    except ValueError as exc:
        print(f"antisway report: {exc}", file=sys.stderr)
        return 2
    out = out_dir or Path(recording_path).parent / "report"
    metrics = write_report(rec, out)
    print(summary(metrics))
    print(f"report: {out}")
    return 1 if metrics["passed"] is False else 0
