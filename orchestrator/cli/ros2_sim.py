"""`fleet ros2-sim`: the scenario's robots simulated behind ROS 2 topics (`ros2.stand_in`), the
stand-in for robots that `fleet run --world ros2` drives. ROS 2 is checked before anything
starts: not installed, or asked for security it cannot give, is one line and exit code 2."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from orchestrator.cli.common import EXIT_CONFIG_ERROR
from protocol.scenario.loading import load_scenario


def add_ros2_sim(sub: Any) -> None:
    """`fleet ros2-sim`."""
    p = sub.add_parser("ros2-sim", help="simulate the scenario's robots behind ROS 2 topics, "
                       "for `fleet run --world ros2`",
                       description="Simulate the scenario's robots behind ROS 2 topics "
                       "(odometry out, velocity commands in), for `fleet run --world ros2`.")
    p.add_argument("config", type=Path, help="scenario YAML (its robots and `ros2` section)")
    p.add_argument("--lockstep", action="store_true",
                   help="step only when every robot's command for the step has come "
                        "(against `fleet run --world ros2 --lockstep`)")
    p.add_argument("--domain-id", type=int, default=None, metavar="N",
                   help="ROS_DOMAIN_ID (default: the scenario's ros2.domain_id, else the "
                        "environment's)")
    p.add_argument("--command-timeout", type=float, default=0.5, metavar="S",
                   help="realtime: a robot with no command for S seconds stops (0.5)")
    p.add_argument("--steps", type=int, default=None, metavar="N",
                   help="leave after N steps (default: run until stopped)")
    p.add_argument("--silence", action="append", default=[], metavar="ROBOT:T[:D]",
                   help="stop publishing ROBOT's odometry T s after the first command came, "
                        "for D s (default: for good), to try how a run handles a body that "
                        "goes silent (and comes back); repeatable")
    p.add_argument("--silence-scan", action="append", default=[], metavar="ROBOT:T[:D]",
                   help="the same for ROBOT's scans (a lidar that stops); repeatable")
    p.add_argument("--scans", action="store_true",
                   help="also publish each robot's sensor_msgs/LaserScan on its scan topic "
                        "(sensing.beams beams over 360 degrees from the body's centre, up to "
                        "sensing.max_range); the default when the scenario's robots read their "
                        "scans (ros2.sensing: scan, the default with sensing.mode: "
                        "range_finder)")
    p.add_argument("--cap-speed", action="append", default=[], metavar="ROBOT:V",
                   help="ROBOT's base saturates at V m/s whatever it is sent (and says so in "
                        "its odometry), to try the world's velocity check; repeatable")
    p.add_argument("--odometry-every", type=int, default=1, metavar="N",
                   help="publish odometry every N-th period only (1), to try how a run names "
                        "odometry slower than its steps")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def ros2_sim(args: argparse.Namespace) -> int:
    from ros2.node import ros2_missing, ros2_security_problem
    if (problem := ros2_missing() or ros2_security_problem()) is not None:
        print(f"fleet ros2-sim: error: {problem}", file=sys.stderr)    # before it starts
        return EXIT_CONFIG_ERROR
    from ros2.stand_in import options_of, serve
    s = load_scenario(args.config)
    try:
        options = options_of(s, args.lockstep, args.domain_id, args.command_timeout,
                             args.steps, args.silence, args.silence_scan, args.scans,
                             args.cap_speed, args.odometry_every, args.quiet)
    except ValueError as err:
        print(f"fleet ros2-sim: error: {err}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    return serve(s, options)
