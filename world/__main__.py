"""`python -m world` (or `fleet world`): the world process, normally started by `fleet run`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from protocol.shell import add_process_args


def build_parser(prog: str = "fleet world") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="Ground truth: integrates the "
                                     "unicycles, simulates sensing, records the trajectory.")
    parser.add_argument("--out", type=Path, required=True, help="run folder for trajectory.npz")
    parser.add_argument("--frames", action="store_true",
                        help="publish a whole-fleet frame per step for a dashboard")
    parser.add_argument("--pace", type=float, default=0.0, metavar="X",
                        help="lockstep: step at most X times real time (default 0: as fast as "
                             "it can)")
    parser.add_argument("--bodies", choices=("simulated", "ros2"), default="simulated",
                        help="who moves the robots: the world's own unicycles (default), or "
                             "robots over ROS 2 (odometry in, velocity commands out; needs "
                             "the [ros2] extra)")
    parser.add_argument("--ros2-publish", action="store_true",
                        help="publish the run's steps on ROS 2 for RViz or Foxglove (/fleet/...)")
    add_process_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.bodies == "ros2" or args.ros2_publish:
        from ros2.node import ros2_missing
        if (missing := ros2_missing()) is not None:
            print(f"world: error: {missing}", file=sys.stderr)
            return 2
    from protocol.shell import leave_when_orphaned
    leave_when_orphaned()
    from protocol.shell import run_process
    from world.process import main_world
    return run_process("world", args, lambda s, transport: main_world(
        s, args.run, transport, args.out, args.realtime, args.start_timeout, args.frames,
        args.pace, args.bodies, args.ros2_publish),
        direct=not args.realtime)


if __name__ == "__main__":
    sys.exit(main())
