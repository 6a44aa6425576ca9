"""What the subcommands share: the scenario and output arguments, warnings, the default run
folder, the outputs a finished run gets."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from orchestrator.outputs.recording_plan import DEFAULT_POINTS
from protocol.shell import EXIT_CONFIG_ERROR



def add_scenario_args(p: argparse.ArgumentParser,
                       what: str = "scenario YAML file (see configs/)") -> None:
    p.add_argument("config", help=what)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set controller.transition=literal or "
                        "--set robots.r2.pose=[0,1,0] (repeatable)")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text[:40]!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def add_output_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-memory", type=float, default=None, metavar="GB",
                   help="memory the run may use, instead of what the machine has available "
                        "(a run estimated to need more is refused before it starts)")
    p.add_argument("--save", type=Path, default=None, metavar="FILE.rrd",
                   help="where to write the run's Rerun recording (default: recording.rrd in "
                        "the run folder)")
    p.add_argument("--no-recording", action="store_true",
                   help="do not write a Rerun recording of the run")
    p.add_argument("--recording", choices=("bounded", "full"), default="bounded",
                   help="bounded (default): the recording logs at most --recording-points "
                        "points, thinning what grows with robots x steps (said in the summary "
                        "and metrics.json); full: every robot's series and a scene at every "
                        "step (trajectory.npz always has every recorded step)")
    p.add_argument("--recording-points", type=_positive_int, default=DEFAULT_POINTS,
                   metavar="N", help=f"the bounded recording's budget of logged points "
                                     f"(default {DEFAULT_POINTS:,}, about 25 MB)")
    p.add_argument("--no-figures", action="store_true",
                   help="do not write the paper-style PNGs into figures/")


def add_ros2_publish_arg(p: argparse.ArgumentParser, live: bool = False) -> None:
    if live:
        p.add_argument("--ros2-publish", action="store_true",
                       help="publish the run on ROS 2 as it goes, for RViz or Foxglove: each "
                            "robot's odometry, control point and virtual agent, the reference "
                            "as a Path and markers of obstacles, security circles and the graph, "
                            "in ros2.frame under /fleet (needs the [ros2] extra)")
        return
    p.add_argument("--ros2-publish", type=_positive_float, nargs="?", const=1.0, default=None,
                   metavar="SPEED", help="publish the run on ROS 2 for RViz or Foxglove, at "
                                         "SPEED times its recorded rate (default 1): odometry, "
                                         "control points, virtual agents, the reference and "
                                         "markers under /fleet (needs the [ros2] extra)")


def publish_on_ros2(command: str, s: Any, arrays: dict, speed: float) -> int:
    """A finished run on ROS 2 (`--ros2-publish SPEED`); 2 with one line if ROS 2 is not
    installed."""
    from ros2.node import ros2_missing
    if (missing := ros2_missing()) is not None:
        print(f"fleet {command}: error: --ros2-publish: {missing}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    from ros2.live_view import publish_run
    steps = len(arrays["pose"])
    print(f"fleet {command}: publishing {steps} steps on ROS 2 under /fleet at {speed:g}x "
          f"({steps * s.dt / speed:.1f} s)", flush=True)
    sent = publish_run(s, arrays, speed)
    print(f"fleet {command}: published {sent} views", flush=True)
    return 0


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and value < 1e6):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return f"{version('formation-lab')} (formation-lab)"
    except PackageNotFoundError:
        return "(formation-lab, not installed)"


class VersionAction(argparse.Action):
    """`--version`, looked up only when asked for (the metadata lookup costs every command
    otherwise)."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, help="print the version and exit")

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> None:
        print(f"fleet {_version()}")
        parser.exit()


def default_run_folder(name: str, overrides: list[str] | tuple[str, ...]) -> Path:
    """`runs/<name>`, or for a run with `--set` a folder of its own, named by the overrides
    (`runs/<name>--dt=0.05`; long or odd ones shortened, with a digest that keeps them
    apart): following a hint to try `--set ...` never replaces the plain run's results."""
    if not overrides:
        return Path("runs") / name
    import hashlib
    import re
    joined = "--".join(overrides)
    slug = re.sub(r"[^A-Za-z0-9._=+-]+", "_", joined).strip("._")
    if len(slug) > 60 or slug != joined or len(overrides) > 1:
        digest = hashlib.blake2b(joined.encode(), digest_size=3).hexdigest()
        slug = f"{slug[:60]}-{digest}"
    return Path("runs") / f"{name}--{slug}"


def recording_budget(args: argparse.Namespace) -> int | None:
    """The recording's budget of points the arguments ask for (None: --recording full)."""
    return None if args.recording == "full" else args.recording_points


def planned_points(s, args: argparse.Namespace, steps: int | None = None) -> int | None:
    """The points the recording of a run of `s` will log (None: no recording)."""
    if args.no_recording:
        return None
    from orchestrator.outputs.recording_plan import plan_recording
    return plan_recording(len(s.robots), s.steps if steps is None else steps, len(s.edges),
                          s.dt, recording_budget(args)).points


def write_outputs(out: Path, s, arrays, recording_id: str, args: argparse.Namespace,
                   drawing=None) -> None:
    """The recording and the figures; what the recording keeps goes into metrics.json
    (`recording`) and, where it left something out, is said."""
    from orchestrator.outputs.recording_plan import plan_recording, trail_steps
    from orchestrator.outputs.results import add_to_metrics, write_outputs
    plan = None
    if not args.no_recording:
        budget = recording_budget(args)
        plan = plan_recording(len(s.robots), len(arrays["t"]), len(s.edges), s.dt, budget)
        add_to_metrics(out, "recording", plan.summary(trail_steps(s.dt)))
        left_out = plan.decimated(trail_steps(s.dt))
        if left_out and not args.quiet:
            print(f"  recording: {plan.points:,} points within {budget:,}: "
                  f"{'; '.join(left_out)} (--recording full keeps everything)")
    written = write_outputs(out, s, arrays, recording_id, drawing=drawing,
                            figures=not args.no_figures, recording=not args.no_recording,
                            recording_path=args.save, recording_plan=plan)
    if written and not args.quiet:
        names = sorted({str(p) if p.parent != out and p.parent.parent != out else
                        (p.name if p.parent == out else p.parent.name + "/") for p in written})
        print(f"  wrote {', '.join(names)}")


def print_warnings(s) -> None:
    from protocol.scenario.preflight import scenario_warnings
    for warning in scenario_warnings(s):
        print(f"warning: {warning}", file=sys.stderr)
