"""`python -m world` (or `fleet world`): the world process, normally started by `fleet run`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from protocol.transport import add_transport_args


def build_parser(prog: str = "fleet world") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="Ground truth: integrates the "
                                     "unicycles, simulates sensing, records the trajectory.")
    parser.add_argument("--scenario", type=Path, required=True, help="scenario YAML file")
    parser.add_argument("--run", required=True, help="run id (the key-expression namespace)")
    parser.add_argument("--out", type=Path, required=True, help="run folder for trajectory.npz")
    parser.add_argument("--realtime", action="store_true", help="run at wall-clock period dt")
    parser.add_argument("--frames", action="store_true",
                        help="publish a whole-fleet frame per step for a dashboard")
    parser.add_argument("--start-timeout", type=float, default=60.0, metavar="S",
                        help="give up if the run has not started after S seconds (default 60)")
    add_transport_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from protocol.scenario import ScenarioError
    from protocol.scenario_file import load_scenario
    from protocol.shell import EXIT_CONFIG_ERROR, EXIT_INTERRUPTED, interrupt_on_signals

    interrupt_on_signals()
    try:
        s = load_scenario(args.scenario)
    except ScenarioError as err:
        print(f"world: error: {err}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    from protocol.transport import Transport, config_from_args
    from world.process import main_world
    try:
        with Transport(config_from_args(args)) as transport:
            return main_world(s, args.run, transport, args.out, args.realtime,
                              args.start_timeout, args.frames)
    except KeyboardInterrupt:
        print("world: interrupted", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
