"""The `fleet` command line.

    fleet check CONFIG [--set key=value ...]      validate a scenario
    fleet sim CONFIG [--out DIR] [--set ...]      in-process reference run

Scenario errors are printed as one line naming the file and key path, with exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from orchestrator.config_file import load_scenario
from protocol.scenario import ScenarioError

EXIT_CONFIG_ERROR = 2


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="scenario YAML file (see configs/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set controller.transition=literal or "
                        "--set robots.r2.pose=[0,1,0] (repeatable)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fleet", description="Distributed formation-tracking lab for differential-drive "
        "robots.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    check = sub.add_parser("check", help="validate a scenario file without running it",
                           description="Validate a scenario file and print a one-line summary.")
    _add_scenario_args(check)

    sim = sub.add_parser("sim", help="run a scenario in-process (the reference engine)",
                         description="Step the whole fleet in one process with the same pure "
                         "functions the robot processes use; write trajectory.npz, metrics.json "
                         "and scenario.yaml to the run folder and print a summary.")
    _add_scenario_args(sim)
    sim.add_argument("--out", type=Path, default=None,
                     help="run folder (default: runs/<scenario name>)")
    sim.add_argument("--quiet", action="store_true", help="do not print the summary table")
    return parser


def _cmd_check(args: argparse.Namespace) -> int:
    s = load_scenario(args.config, args.overrides)
    print(f"{args.config}: ok: {s.name}: {len(s.robots)} robots, leader {s.leader}, "
          f"{len(s.edges)} edges, {len(s.obstacles)} obstacles, {s.steps} steps of "
          f"{s.dt * 1000:g} ms, sensing {s.sensing.mode}")
    return 0


def _cmd_sim(args: argparse.Namespace) -> int:
    from orchestrator.metrics import compute_metrics, summary_table
    from orchestrator.reference_runner import simulate
    from orchestrator.results import write_run

    s = load_scenario(args.config, args.overrides)
    trajectory = simulate(s)
    arrays = trajectory.arrays()
    metrics = compute_metrics(s, arrays, trajectory.wall_s)
    out = write_run(args.out or Path("runs") / s.name, s, arrays, metrics)
    if not args.quiet:
        print(f"fleet sim: {s.name}  ->  {out}")
        print(summary_table(metrics))
    for warning in metrics["warnings"]:
        print(f"warning: {warning}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handlers = {"check": _cmd_check, "sim": _cmd_sim}
    try:
        return handlers[args.command](args)
    except ScenarioError as err:
        print(f"fleet {args.command}: error: {err}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    except KeyboardInterrupt:
        print(f"fleet {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
