"""`fleet sim`: the in-process engine, its run folder, summary and outputs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from engine.threads import ROBOTS_PER_THREAD, threads_for
from orchestrator.cli.common import (add_output_args, add_ros2_publish_arg, add_scenario_args,
                                     default_run_folder, planned_points, print_warnings,
                                     publish_on_ros2, write_outputs)
from protocol.scenario.errors import ScenarioError
from protocol.scenario.loading import load_scenario


def add_sim(sub: Any) -> None:
    """`fleet sim`."""
    sim = sub.add_parser("sim", help="run a scenario in-process (the reference engine)",
                         description="Step the whole fleet in one process with the same pure "
                         "functions the robot processes use; write trajectory.npz, metrics.json "
                         "and scenario.yaml to the run folder and print a summary.")
    add_scenario_args(sim)
    sim.add_argument("--out", type=Path, default=None,
                     help="run folder (default: runs/<scenario name>, or runs/<scenario "
                          "name>--<overrides> with --set)")
    sim.add_argument("--quiet", action="store_true", help="do not print the summary table")
    sim.add_argument("--record-every", type=int, default=1, metavar="K",
                     help="keep every K-th step in trajectory.npz (1: all); the metrics are "
                          "still of every step. Without faults the engine then holds K steps "
                          "at a time, so a long run of many robots fits in memory")
    sim.add_argument("--threads", type=int, default=None, metavar="N",
                     help="step the fleet on N threads, each over its own slice of the robots "
                          "(the same results bit for bit; default: one per usable core, from "
                          f"{2 * ROBOTS_PER_THREAD} robots on, below which a second thread "
                          "does not pay)")
    add_output_args(sim)
    add_ros2_publish_arg(sim)


def sim(args: argparse.Namespace) -> int:
    from engine.metrics import compute_metrics, summary_table
    from engine.runner import simulate
    from orchestrator.outputs.results import (RunFolder, estimated_trajectory_bytes, output_error,
                                      write_run, write_status)

    from protocol.scenario.preflight import check_run_memory
    s = load_scenario(args.config, args.overrides)
    if args.ros2_publish is not None:
        from ros2.node import ros2_missing
        if (missing := ros2_missing()) is not None:     # said before the run, not after
            print(f"fleet sim: error: --ros2-publish: {missing}", file=sys.stderr)
            return 2
    if args.record_every < 1:
        raise ScenarioError("--record-every", f"must be at least 1, got {args.record_every}")
    if args.threads is not None and args.threads < 1:
        raise ScenarioError("--threads", f"must be at least 1, got {args.threads}")
    threads = threads_for(len(s.robots)) if args.threads is None else args.threads
    kept = -(-s.steps // args.record_every)
    check_run_memory(s, args.max_memory, str(args.config), args.record_every,
                     planned_points(s, args, kept), figures=not args.no_figures,
                     figure_child=not (args.no_figures or args.no_recording))
    print_warnings(s)
    out = args.out or default_run_folder(s.name, args.overrides)
    folder = RunFolder.open(out, estimated_trajectory_bytes(s) // args.record_every)
    # a child loads the plotting code while this process simulates, then draws the figures
    # while this one writes the metrics, the run folder and the recording (two cores)
    from orchestrator.outputs.results import FigureDrawer
    drawing = FigureDrawer.start() if not (args.no_figures or args.no_recording) else None
    try:
        trajectory = simulate(s, record_every=args.record_every, threads=threads)
    except BaseException:
        if drawing is not None:
            drawing.discard()
        raise
    arrays = trajectory.arrays()
    if drawing is not None:
        drawing.draw(s, arrays)

    def measure() -> dict[str, Any]:
        metrics = compute_metrics(s, arrays, trajectory.wall_s, trajectory.running, threads,
                                  trajectory.true_clearance)
        if args.record_every > 1:
            metrics["recorded_every_steps"] = args.record_every
        return metrics
    try:
        metrics = write_run(folder.work, s, arrays, measure)   # measured while it writes
        if not args.quiet:
            on = f"  ({threads} threads)" if threads > 1 else ""
            print(f"fleet sim: {s.name}  ->  {out}{on}")
            print(summary_table(metrics))
        write_outputs(folder.work, s, arrays, f"sim-{s.name}", args, drawing)
        drawing = None
        write_status(folder.work, "completed", s.steps, s.steps, engine="sim")
    except OSError as err:
        if drawing is not None:
            drawing.discard()
        problem = output_error(err, folder.work)
        try:
            write_status(folder.work, "failed", s.steps, s.steps, str(problem), engine="sim")
        except OSError:
            pass
        print(f"fleet sim: error: {problem}", file=sys.stderr)
        print(f"fleet sim: what was written is in "
              f"{folder.describe(folder.commit(complete=False))}", file=sys.stderr)
        return 1
    folder.commit(complete=True)
    if args.quiet:                  # otherwise the summary table has said them
        for warning in metrics["warnings"]:
            print(f"warning: {warning}", file=sys.stderr)
    if args.ros2_publish is not None:
        return publish_on_ros2("sim", s, arrays, args.ros2_publish)
    return 0
