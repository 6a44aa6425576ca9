"""The `fleet` command line.

    fleet check CONFIG [--set key=value ...]      validate a scenario or an experiment
    fleet sim CONFIG [--out DIR] [--set ...]      in-process reference run
    fleet run CONFIG [--realtime] [--out DIR]     the fleet of processes over Zenoh
    fleet search EXPERIMENT [--optimizer ...]     search fault schedules for a counterexample
    fleet snapshot RUN --out PNG [--at SECONDS]   the dashboard's formation view as a picture
    fleet ros2-sim CONFIG [--lockstep]            the robots behind ROS 2 topics (`run --world ros2`)
    fleet rviz CONFIG [--out FILE.rviz]           an RViz 2 view of what the fleet publishes
    fleet agent ... / fleet world ...             one process of a fleet (started by `run`)

Scenario errors are printed as one line naming the file and key path, with exit code 2. So are
output folders that cannot be used (naming the path and the reason); an output that cannot be
written at run time is one line with exit code 1, followed by what was saved where. An
interrupted run exits with 130 and says what was saved where.

One module per subcommand (or a few small ones): each adds its parser and runs it.
"""

from __future__ import annotations

import argparse
import sys

from orchestrator.cli import (check, experiment, ros2_sim, run, rviz, search, sim, snapshot,
                              tools)
from orchestrator.cli.common import VersionAction, default_run_folder
from protocol.shell import EXIT_CONFIG_ERROR
from protocol.scenario.errors import ScenarioError

__all__ = ["build_parser", "default_run_folder", "main"]

SUBCOMMANDS = (
    (check.add_check, check.check), (sim.add_sim, sim.sim), (run.add_run, run.run),
    (experiment.add_experiment, experiment.experiment), (search.add_search, search.search),
    (check.add_generate, check.generate),
    (tools.add_report, tools.report), (tools.add_replay, tools.replay),
    (snapshot.add_snapshot, snapshot.snapshot),
    (tools.add_host, None), (tools.add_certs, tools.certs), (tools.add_hosts, tools.hosts),
    (tools.add_processes, None), (ros2_sim.add_ros2_sim, ros2_sim.ros2_sim),
    (rviz.add_rviz, rviz.rviz))
"""Each subcommand's parser, and what runs it (None: a process with its own parser, run by
`main` before any parsing)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fleet", description="Distributed formation-tracking lab for differential-drive "
        "robots.")
    parser.add_argument("--version", action=VersionAction)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add, handler in SUBCOMMANDS:
        before = set(sub.choices)
        add(sub)
        for name in set(sub.choices) - before:
            sub.choices[name].set_defaults(handler=handler)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "host":
        from orchestrator.hosts.daemon import main as host_main
        return host_main(argv[1:])
    if argv and argv[0] in ("agent", "world"):
        # a single process of a fleet: its own parser and shell (the subparsers above only
        # document it in `fleet --help`)
        from agent.__main__ import main as agent_main
        from world.__main__ import main as world_main
        return (agent_main if argv[0] == "agent" else world_main)(argv[1:])
    args = build_parser().parse_args(argv)
    from orchestrator.outputs.results import OutputError
    try:
        return args.handler(args)
    except ScenarioError as err:
        print(f"fleet {args.command}: error: {err}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    except OutputError as err:
        print(f"fleet {args.command}: error: {err}", file=sys.stderr)
        return EXIT_CONFIG_ERROR if err.before_run else 1
    except OSError as err:
        if not err.filename:
            raise
        print(f"fleet {args.command}: error: {err.filename}: {err.strerror}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"fleet {args.command}: interrupted; every process was stopped", file=sys.stderr)
        return 130
