"""`python -m agent` (or `fleet agent`): one robot process, normally started by `fleet run`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from protocol.transport import add_transport_args


def build_parser(prog: str = "fleet agent") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="One robot's controller: subscribes "
                                     "to its sensing and its neighbours' states over Zenoh and "
                                     "publishes its state and command.")
    parser.add_argument("--scenario", type=Path, required=True, help="scenario YAML file")
    parser.add_argument("--id", required=True, help="this robot's id in the scenario")
    parser.add_argument("--run", required=True, help="run id (the key-expression namespace)")
    parser.add_argument("--realtime", action="store_true", help="run at wall-clock period dt")
    parser.add_argument("--join", action="store_true",
                        help="join a running fleet (a restart): do not wait for the start")
    parser.add_argument("--start-timeout", type=float, default=60.0, metavar="S",
                        help="give up if the run has not started after S seconds (default 60)")
    add_transport_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from agent.process import main_agent
    from protocol.scenario import ScenarioError
    from protocol.shell import run_process

    def validate(s) -> None:
        if args.id not in s.robot_ids:
            raise ScenarioError("", f"robot {args.id!r} is not in the scenario", str(args.scenario))

    return run_process(args.id, args, lambda s, transport: main_agent(
        s, args.id, args.run, transport, args.realtime, args.start_timeout, args.join), validate)


if __name__ == "__main__":
    sys.exit(main())
