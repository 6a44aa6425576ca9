"""`fleet rviz CONFIG`: an RViz 2 configuration of the scenario's fleet (`ros2.rviz`), showing
what `--ros2-publish` and `fleet ros2-sim` send; `rviz2 -d FILE` opens it. Needs no ROS 2 here."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from protocol.scenario.loading import load_scenario


def add_rviz(sub: Any) -> None:
    """`fleet rviz`."""
    p = sub.add_parser("rviz", help="write an RViz 2 configuration of the scenario's fleet",
                       description="Write an RViz 2 configuration (for `rviz2 -d FILE`) that "
                       "shows what `--ros2-publish` sends (every robot's odometry, control "
                       "point and virtual agent, the reference path, obstacles, security "
                       "regions and the communication graph) and the robots' own odometry "
                       "(`fleet ros2-sim`, or the robots), all in the scenario's ros2.frame, "
                       "its fixed frame: no TF needed.")
    p.add_argument("config", type=Path, help="scenario YAML")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    p.add_argument("--out", type=Path, default=None, metavar="FILE.rviz",
                   help="where to write it (default: standard output)")


def rviz(args: argparse.Namespace) -> int:
    from protocol.scenario.sections.ros2 import ros2_of
    from ros2.rviz import rviz_yaml
    s = load_scenario(args.config, args.overrides)
    text = rviz_yaml(s, ros2_of(s))
    if args.out is None:
        sys.stdout.write(text)
        return 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"fleet rviz: wrote {args.out} (open it with `rviz2 -d {args.out}`)")
    return 0
