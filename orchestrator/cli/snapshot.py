"""`fleet snapshot`: a PNG of the dashboard's formation view at one instant of a finished run,
drawn without a display (matplotlib, `orchestrator.outputs.snapshot`)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from protocol.scenario.errors import ScenarioError


def add_snapshot(sub: Any) -> None:
    """`fleet snapshot`."""
    snapshot = sub.add_parser(
        "snapshot", help="write a PNG of the dashboard's formation view at a time of a run",
        description="Draw the dashboard's formation view of a run folder (its trajectory.npz "
        "and scenario.yaml) at one instant, without a display: robots with their headings, "
        "control points and names, their trails over the last 5 s and whole paths, the "
        "virtual agents and the desired formation, m(t) and its path, obstacles with their "
        "security circles, and the communication graph, in the dashboard's colours.")
    snapshot.add_argument("run_dir", type=Path, metavar="RUN", help="a run folder")
    snapshot.add_argument("--out", type=Path, required=True, metavar="PNG",
                          help="the picture to write (replaced if it exists)")
    snapshot.add_argument("--at", type=float, default=None, metavar="SECONDS",
                          help="the sim time to show, within the run (default: its end)")


def _check_out(out: Path) -> None:
    """An --out that cannot be written is a usage error, found before anything is drawn."""
    from orchestrator.outputs.results import OutputError
    folder = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise OutputError(out, "is a folder; give a file name (.png)", before_run=True)
    if not folder.is_dir():
        raise OutputError(out, f"no folder {folder}", before_run=True)
    if not os.access(folder, os.W_OK | os.X_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise OutputError(out, "permission denied", before_run=True)


def snapshot(args: argparse.Namespace) -> int:
    from orchestrator.outputs.results import output_error, read_run
    s, arrays = read_run(args.run_dir)
    _check_out(args.out)
    from orchestrator.outputs.snapshot import step_at, write_snapshot
    try:
        step_at(arrays["t"], args.at)
    except ValueError as err:
        raise ScenarioError("--at", str(err), str(args.run_dir)) from None
    try:
        path, k = write_snapshot(s, arrays, args.out, args.at)
    except OSError as err:
        raise output_error(err, args.out, before_run=True) from None
    print(f"fleet snapshot: wrote {path} (t = {arrays['t'][k]:.3f} s, step {k})")
    return 0
