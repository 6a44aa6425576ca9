"""`fleet check` and `fleet generate`: scenarios and experiments validated, scenarios generated."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from orchestrator.cli.common import add_scenario_args, print_warnings
from protocol.scenario.errors import ScenarioError
from protocol.scenario.loading import load_scenario


def add_check(sub: Any) -> None:
    """`fleet check`."""
    check = sub.add_parser("check", help="validate a scenario or experiment file without "
                           "running it",
                           description="Validate a scenario file, or an experiment file (every "
                           "run it expands to), and print a one-line summary; the first error "
                           "is one line naming the file (and the run) and the key path, with "
                           "exit code 2.")
    add_scenario_args(check, "scenario or experiment YAML file (see configs/, "
                       "configs/experiments/)")


def check(args: argparse.Namespace) -> int:
    from orchestrator.experiments.experiment import is_experiment_file
    from protocol.scenario.preflight import format_bytes, run_memory
    if is_experiment_file(args.config):
        return _check_experiment(args)
    s = load_scenario(args.config, args.overrides)
    from orchestrator.outputs.recording_plan import plan_recording
    points = plan_recording(len(s.robots), s.steps, len(s.edges), s.dt).points
    memory = run_memory(s, recording_points=points, figures=True, figure_child=True)
    print(f"{args.config}: ok: {s.name}: {len(s.robots)} robots, leader {s.leader}, "
          f"{len(s.edges)} edges, {len(s.obstacles)} obstacles, {s.steps} steps of "
          f"{s.dt * 1000:g} ms, sensing {s.sensing.mode}, trajectory "
          f"~{format_bytes(memory.trajectory)} (a run needs ~{format_bytes(memory.peak)} "
          f"with the default recording and figures)")
    print(_delay_margin(s))
    print_warnings(s)
    return 0


def _delay_margin(s) -> str:
    """The consensus' predicted delay margins for the scenario's graph (`engine.theory`)."""
    from engine import theory
    from protocol.scenario.spec import DEFAULT_LAW
    if s.controller.law != DEFAULT_LAW:
        return (f"delay margin: derived for the paper's law, not {s.controller.law} "
                f"(docs/decisions.md D10)")
    if len(s.robots) > theory.PREDICT_MAX_ROBOTS:
        return (f"delay margin: not computed above {theory.PREDICT_MAX_ROBOTS} robots (dense "
                f"eigenvalues; docs/decisions.md D10)")
    return theory.predict(s).line()


def _check_experiment(args: argparse.Namespace) -> int:
    """Every run of the experiment is validated as it is loaded; the summary, then each distinct
    warning once, with the first run it is about."""
    from orchestrator.experiments.experiment import expand, load_experiment
    from protocol.scenario.parse import parse_scenario
    from protocol.scenario.preflight import scenario_warnings
    exp = load_experiment(args.config, args.overrides)
    specs = expand(exp)
    steps = sorted({parse_scenario(spec.scenario).steps for spec in specs})
    shown = f"{steps[0]}" if len(steps) == 1 else f"{steps[0]}-{steps[-1]}"
    print(f"{args.config}: ok: experiment {exp.name}: {len(specs)} runs ({exp.engine} engine), "
          f"{shown} steps each")
    seen: set[str] = set()
    for spec in specs:
        for warning in scenario_warnings(parse_scenario(spec.scenario)):
            if warning not in seen:
                seen.add(warning)
                print(f"warning: run {spec.label}: {warning}", file=sys.stderr)
    return 0


def add_generate(sub: Any) -> None:
    """`fleet generate`."""
    from protocol.scenario.generators import REFERENCES, SHAPES
    generate = sub.add_parser(
        "generate", help="write a generated scenario (grid, ring, random points, a shape's "
        "outline) to stdout",
        description="Generate a scenario of any size: a formation (grid, ring, "
        "random-geometric: random points no closer than --spacing, shape: along a polygon's "
        "outline), a connected graph (each robot linked to its --degree nearest, components "
        "joined), a reference and optional point columns, with starts that `fleet check` "
        "accepts. Writes YAML to stdout, e.g. fleet generate ring --robots 1000 > ring.yaml")
    generate.add_argument("shape", choices=SHAPES)
    generate.add_argument("--robots", type=int, required=True, metavar="N")
    generate.add_argument("--spacing", type=float, default=1.0, metavar="M",
                          help="distance between neighbouring robots [m] (1.0)")
    generate.add_argument("--degree", type=int, default=4, metavar="K",
                          help="link each robot to its K nearest (4; a ring graph, K = 2, "
                               "makes long chains in which this law's formation does not "
                               "hold: 100 robots, 60 s, spread 18-41 m and hundreds of "
                               "collisions, against 1.5 m and none with K = 4)")
    generate.add_argument("--outline", default=None, metavar="X,Y;X,Y;...",
                          help="shape: the polygon's vertices (default: a five-pointed star)")
    generate.add_argument("--reference", choices=REFERENCES, default="circle",
                          help="circle (radius --reference-radius, period --period), line "
                               "(--reference-radius along x over --period) or still")
    generate.add_argument("--reference-radius", type=float, default=5.0, metavar="M")
    generate.add_argument("--period", type=float, default=120.0, metavar="S")
    generate.add_argument("--obstacles", type=int, default=0, metavar="K",
                          help="point columns at random where the formation goes, clear of "
                               "the starts and of each other (0)")
    generate.add_argument("--obstacle-sigma", type=float, default=0.5, metavar="M")
    generate.add_argument("--duration", type=float, default=60.0, metavar="S")
    generate.add_argument("--dt", type=float, default=0.025, metavar="S")
    generate.add_argument("--seed", type=int, default=0)
    generate.add_argument("--name", default=None, help="scenario name (default SHAPE-N)")


def generate(args: argparse.Namespace) -> int:
    from protocol.scenario.parse import parse_scenario
    from protocol.scenario.generators import STAR, GeneratorSpec, generate, scenario_yaml
    outline = STAR
    if args.outline:
        try:
            outline = tuple((float(x), float(y)) for x, y in
                            (v.split(",") for v in args.outline.split(";")))
        except ValueError:
            raise ScenarioError("--outline", f"{args.outline!r} is not X,Y;X,Y;...") from None
    spec = GeneratorSpec(args.shape, args.robots, args.spacing, args.degree, outline,
                         args.reference, args.reference_radius, args.period, args.obstacles,
                         args.obstacle_sigma, args.duration, args.dt, args.seed,
                         name=args.name)
    data = generate(spec)
    parse_scenario(data, "generated scenario")      # what fleet check will say of it
    command = " ".join(["fleet generate", *sys.argv[2:]]) if sys.argv[1:2] == ["generate"] \
        else "fleet generate"
    sys.stdout.write(scenario_yaml(data, f"generated by: {command}"))
    return 0
