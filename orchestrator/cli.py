"""The `fleet` command line.

    fleet check CONFIG [--set key=value ...]      validate a scenario or an experiment
    fleet sim CONFIG [--out DIR] [--set ...]      in-process reference run
    fleet run CONFIG [--realtime] [--out DIR]     the fleet of processes over Zenoh
    fleet agent ... / fleet world ...             one process of a fleet (started by `run`)

Scenario errors are printed as one line naming the file and key path, with exit code 2. So are
output folders that cannot be used (naming the path and the reason); an output that cannot be
written at run time is one line with exit code 1, followed by what was saved where. An
interrupted run exits with 130 and says what was saved where.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from protocol.scenario.loading import load_scenario
from protocol.scenario.errors import ScenarioError

EXIT_CONFIG_ERROR = 2


def _add_scenario_args(p: argparse.ArgumentParser,
                       what: str = "scenario YAML file (see configs/)") -> None:
    p.add_argument("config", help=what)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set controller.transition=literal or "
                        "--set robots.r2.pose=[0,1,0] (repeatable)")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return f"{version('formation-lab')} (formation-lab)"
    except PackageNotFoundError:
        return "(formation-lab, not installed)"


class _VersionAction(argparse.Action):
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fleet", description="Distributed formation-tracking lab for differential-drive "
        "robots.")
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    check = sub.add_parser("check", help="validate a scenario or experiment file without "
                           "running it",
                           description="Validate a scenario file, or an experiment file (every "
                           "run it expands to), and print a one-line summary; the first error "
                           "is one line naming the file (and the run) and the key path, with "
                           "exit code 2.")
    _add_scenario_args(check, "scenario or experiment YAML file (see configs/, "
                       "configs/experiments/)")

    sim = sub.add_parser("sim", help="run a scenario in-process (the reference engine)",
                         description="Step the whole fleet in one process with the same pure "
                         "functions the robot processes use; write trajectory.npz, metrics.json "
                         "and scenario.yaml to the run folder and print a summary.")
    _add_scenario_args(sim)
    sim.add_argument("--out", type=Path, default=None,
                     help="run folder (default: runs/<scenario name>, or runs/<scenario "
                          "name>--<overrides> with --set)")
    sim.add_argument("--quiet", action="store_true", help="do not print the summary table")
    sim.add_argument("--record-every", type=int, default=1, metavar="K",
                     help="keep every K-th step in trajectory.npz (1: all); the metrics are "
                          "still of every step. Without faults the engine then holds K steps "
                          "at a time, so a long run of many robots fits in memory")
    _add_output_args(sim)

    run = sub.add_parser("run", help="run a scenario as a fleet of processes over Zenoh",
                         description="Spawn a world process and one process per robot, connected "
                         "over Zenoh on loopback; run the scenario in lockstep (deterministic, "
                         "equal to `fleet sim`) or in real time; collect trajectory.npz, "
                         "metrics.json, stats.json and logs/ in the run folder.")
    _add_scenario_args(run)
    run.add_argument("--out", type=Path, default=None,
                     help="run folder (default: runs/<scenario name>, or runs/<scenario "
                          "name>--<overrides> with --set)")
    run.add_argument("--realtime", action="store_true",
                     help="every process runs at wall-clock period dt, latest value wins")
    run.add_argument("--hold", action="store_true",
                     help="lockstep: every process connected and ready, wait for SIGUSR1 "
                          "(`kill -USR1 PID`, the PID printed) before the start; in any "
                          "lockstep run each SIGUSR1 then holds the run before its next step or "
                          "releases it (the result does not change)")
    run.add_argument("--hold-at", type=int, default=None, metavar="STEP",
                     help="lockstep: hold the run before step STEP (released by SIGUSR1)")
    run.add_argument("--pace", type=float, default=0.0, metavar="X",
                     help="lockstep: at most X times real time (--pace 1 to watch a dashboard "
                          "as it runs; the result does not change; default: as fast as it "
                          "can)")
    run.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                     help="Zenoh JSON5 config every process starts from (endpoints are set "
                          "on top of it)")
    multi = run.add_argument_group("several machines")
    multi.add_argument("--hosts", default=None, metavar="A,B,...",
                       help="run on these `fleet host` daemons: robots round robin in robot "
                            "order, the world and the dashboard on the first (a scenario's "
                            "`placement:` says otherwise)")
    multi.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="a host daemon's endpoint, e.g. tls/10.0.0.2:7447 (tcp/ with "
                            "--insecure; repeatable)")
    multi.add_argument("--listen", default=None, metavar="ENDPOINT",
                       help="with --insecure: this machine's endpoint the hosts' processes "
                            "connect to, e.g. tcp/10.0.0.1:7500")
    secure = run.add_argument_group("secure run (mutual TLS, access rules; see `fleet certs`)")
    secure.add_argument("--secure", action="store_true",
                        help="every process a client of a router over mutual TLS with its own "
                             "certificate, listening nowhere; the router enforces access rules "
                             "made from the scenario (the default with --hosts)")
    secure.add_argument("--certs", type=Path, default=None, metavar="DIR",
                        help="the certificate folder made by `fleet certs` (needed by --secure)")
    secure.add_argument("--insecure", action="store_true",
                        help="with --hosts: the plain topology (every process listens on its "
                             "host's address; anyone who reaches it can read every message)")
    run.add_argument("--start-timeout", type=float, default=None, metavar="S",
                     help="fail if the fleet is not connected after S seconds "
                          "(default 30 + 0.2 per robot)")
    run.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    _add_output_args(run)
    live = run.add_argument_group("live dashboard")
    live.add_argument("--dashboard", action="store_true",
                      help="open the native Rerun viewer (where there is a display; a run "
                           "without one goes on and says so)")
    live.add_argument("--web", action="store_true",
                      help="serve the Rerun web viewer on localhost during the run and after "
                           "it, until Ctrl-C")
    live.add_argument("--web-port", type=int, default=9090, help="web viewer port (9090)")
    live.add_argument("--grpc-port", type=int, default=9876, help="Rerun gRPC port (9876)")
    live.add_argument("--bind", default="127.0.0.1",
                      help="address the dashboard's servers bind (127.0.0.1)")

    experiment = sub.add_parser(
        "experiment", help="run a scripted experiment (fault timeline, sweep, repetitions)",
        description="Run every combination of an experiment's sweep, for every repetition "
        "(seed), as lockstep fleets (engine fleet, the default) or in-process (engine sim, in "
        "parallel, the same runs faster); "
        "write runs/<label>/ (trajectory, metrics, history.jsonl, check.json), results.csv "
        "(rewritten as each run finishes, so an interrupted sweep keeps what finished) and "
        "plots/<metric>.png. Progress (runs done, rate, ETA; a fleet run's steps) goes to "
        "stderr: a bar on a terminal, a few plain lines otherwise. See configs/experiments/.")
    experiment.add_argument("file", type=Path, metavar="FILE", help="experiment YAML")
    experiment.add_argument("--set", dest="overrides", action="append", default=[],
                            metavar="KEY=VALUE",
                            help="override a key of the base scenario for every run, after the "
                                 "experiment's own `set`, e.g. --set duration=20 (repeatable; "
                                 "as in fleet sim --set)")
    experiment.add_argument("--only", action="append", default=[], metavar="PATTERN",
                            help="make only the runs whose label matches the glob pattern, e.g. "
                                 "--only 'loss=0.2*' (repeatable: any of them); results.csv and "
                                 "the plots then hold those runs; none matching is an error")
    experiment.add_argument("--resume", action="store_true",
                            help="skip the runs already completed in the output folder (same "
                                 "label, scenario and engine, status completed): an interrupted "
                                 "sweep goes on and ends with the results.csv of an "
                                 "uninterrupted one")
    experiment.add_argument("--dry-run", action="store_true",
                            help="list the runs it would make, by label, and exit; run nothing")
    experiment.add_argument("--out", type=Path, default=None,
                            help="output folder (default: runs/experiments/<name>)")
    experiment.add_argument("--workers", type=int, default=None,
                            help="parallel runs (sim engine; default and maximum: the cores)")
    experiment.add_argument("--engine", choices=("sim", "fleet"), default=None,
                            help="override the experiment's engine")
    experiment.add_argument("--executor", default="local", metavar="local|dask://HOST:PORT",
                            help="where the runs are made: a pool of --workers processes here "
                                 "(local, the default), or a Dask cluster's workers, given "
                                 "its scheduler (needs the cluster extra: pip install "
                                 "'formation-lab[cluster]'); see README, Sweeps on several "
                                 "machines")
    experiment.add_argument("--quiet", action="store_true",
                            help="no progress lines or summary")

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

    report = sub.add_parser("report", help="write paper-style figures of a finished run",
                            description="Draw trajectories (real and virtual agents, obstacles), "
                            "the leader's tracking error, consensus errors, v, omega and h per "
                            "robot as PNGs into DIR/figures/.")
    report.add_argument("run_dir", type=Path, metavar="DIR", help="a run folder")

    replay = sub.add_parser("replay", help="log a finished run into the Rerun viewer or a file",
                            description="Log a finished run (trajectory.npz) with the "
                            "dashboard's layout: into an .rrd file (--save), a web viewer on "
                            "localhost (--web, until Ctrl-C), or the native viewer where there "
                            "is a display (default).")
    replay.add_argument("run_dir", type=Path, metavar="DIR", help="a run folder")
    replay.add_argument("--save", type=Path, default=None, metavar="FILE.rrd")
    replay.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1")
    replay.add_argument("--web-port", type=int, default=9090)
    replay.add_argument("--grpc-port", type=int, default=9876)
    replay.add_argument("--bind", default="127.0.0.1", help="address the servers bind")

    from orchestrator.hosts.daemon import build_parser as host_parser
    sub.add_parser("host", help="a daemon that runs fleet processes on this machine for "
                   "`fleet run --hosts`", parents=[host_parser()], add_help=False,
                   description=host_parser().description)
    certs = sub.add_parser("certs", help="make a CA and a key + certificate per fleet process",
                           description="A certificate authority and one EC P-256 key and "
                           "certificate per robot, the world, the dashboard, the orchestrator "
                           "and each host's router (CN: the robot id, world, dashboard, "
                           "orchestrator, host-<name>), every file owner-only (0600).")
    certs.add_argument("dir", type=Path, metavar="DIR", help="where to write them")
    certs.add_argument("--scenario", type=Path, required=True, metavar="CONFIG",
                       help="the scenario whose robots get certificates")
    certs.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    certs.add_argument("--hosts", default=None, metavar="A,B,...",
                       help="the hosts whose routers get certificates (default: this machine, "
                            "`local`); also writes DIR/hosts/<name>/ for each, with only the "
                            "keys of what a run with the same --hosts places there, and "
                            "DIR/orchestrator/")
    certs.add_argument("--address", action="append", default=[], metavar="[HOST=]IP",
                       help="an address a router is reached at, in its certificate besides "
                            "127.0.0.1 and localhost: IP for every host, HOST=IP for one "
                            "(repeatable)")
    certs.add_argument("--force", action="store_true", help="replace existing files")
    hosts = sub.add_parser("hosts", help="list the live `fleet host` daemons",
                           description="List the `fleet host` daemons reachable through the "
                           "given endpoints: name, address, pid and the runs they hold.")
    hosts.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                       help="a host daemon's endpoint (repeatable)")
    hosts.add_argument("--timeout", type=float, default=2.0, metavar="S")
    hosts.add_argument("--certs", type=Path, default=None, metavar="DIR",
                       help="reach secure daemons (tls/ endpoints) with the orchestrator's "
                            "certificate from this folder")
    from agent.__main__ import build_parser as agent_parser
    from world.__main__ import build_parser as world_parser
    sub.add_parser("agent", help="one robot process (normally started by `fleet run`)",
                   parents=[agent_parser()], add_help=False,
                   description=agent_parser().description)
    sub.add_parser("world", help="the world process (normally started by `fleet run`)",
                   parents=[world_parser()], add_help=False,
                   description=world_parser().description)
    return parser


def _add_output_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-memory", type=float, default=None, metavar="GB",
                   help="memory the run may use, instead of what the machine has available "
                        "(a run estimated to need more is refused before it starts)")
    p.add_argument("--save", type=Path, default=None, metavar="FILE.rrd",
                   help="where to write the run's Rerun recording (default: recording.rrd in "
                        "the run folder)")
    p.add_argument("--no-recording", action="store_true",
                   help="do not write a Rerun recording of the run")
    p.add_argument("--no-figures", action="store_true",
                   help="do not write the paper-style PNGs into figures/")


def _write_outputs(out: Path, s, arrays, recording_id: str, args: argparse.Namespace,
                   drawing=None) -> None:
    from orchestrator.outputs.results import write_outputs
    written = write_outputs(out, s, arrays, recording_id, drawing=drawing,
                            figures=not args.no_figures,
                            recording=not args.no_recording, recording_path=args.save)
    if written and not args.quiet:
        names = sorted({str(p) if p.parent != out and p.parent.parent != out else
                        (p.name if p.parent == out else p.parent.name + "/") for p in written})
        print(f"  wrote {', '.join(names)}")


def _print_warnings(s) -> None:
    from protocol.scenario.checks import scenario_warnings
    for warning in scenario_warnings(s):
        print(f"warning: {warning}", file=sys.stderr)


def _cmd_check(args: argparse.Namespace) -> int:
    from orchestrator.experiments.experiment import is_experiment_file
    from protocol.scenario.checks import format_bytes, run_memory
    if is_experiment_file(args.config):
        return _check_experiment(args)
    s = load_scenario(args.config, args.overrides)
    memory = run_memory(s)
    print(f"{args.config}: ok: {s.name}: {len(s.robots)} robots, leader {s.leader}, "
          f"{len(s.edges)} edges, {len(s.obstacles)} obstacles, {s.steps} steps of "
          f"{s.dt * 1000:g} ms, sensing {s.sensing.mode}, trajectory "
          f"~{format_bytes(memory.trajectory)} (a run needs ~{format_bytes(memory.peak)})")
    _print_warnings(s)
    return 0


def _check_experiment(args: argparse.Namespace) -> int:
    """Every run of the experiment is validated as it is loaded; the summary, then each distinct
    warning once, with the first run it is about."""
    from orchestrator.experiments.experiment import expand, load_experiment
    from protocol.scenario.parse import parse_scenario
    from protocol.scenario.checks import scenario_warnings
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


def _cmd_generate(args: argparse.Namespace) -> int:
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


def _cmd_sim(args: argparse.Namespace) -> int:
    from engine.metrics import compute_metrics, summary_table
    from engine.runner import simulate
    from orchestrator.outputs.results import (RunFolder, estimated_trajectory_bytes, output_error,
                                      write_run, write_status)

    from protocol.scenario.checks import check_run_memory
    s = load_scenario(args.config, args.overrides)
    if args.record_every < 1:
        raise ScenarioError("--record-every", f"must be at least 1, got {args.record_every}")
    check_run_memory(s, args.max_memory, str(args.config), args.record_every)
    _print_warnings(s)
    out = args.out or default_run_folder(s.name, args.overrides)
    folder = RunFolder.open(out, estimated_trajectory_bytes(s) // args.record_every)
    # a child loads the plotting code while this process simulates, then draws the figures
    # while this one writes the metrics, the run folder and the recording (two cores)
    from orchestrator.outputs.results import FigureDrawer
    drawing = FigureDrawer.start() if not (args.no_figures or args.no_recording) else None
    try:
        trajectory = simulate(s, record_every=args.record_every)
    except BaseException:
        if drawing is not None:
            drawing.discard()
        raise
    arrays = trajectory.arrays()
    if drawing is not None:
        drawing.draw(s, arrays)
    metrics = compute_metrics(s, arrays, trajectory.wall_s, trajectory.running)
    if args.record_every > 1:
        metrics["recorded_every_steps"] = args.record_every
    try:
        write_run(folder.work, s, arrays, metrics)
        if not args.quiet:
            print(f"fleet sim: {s.name}  ->  {out}")
            print(summary_table(metrics))
        _write_outputs(folder.work, s, arrays, f"sim-{s.name}", args, drawing)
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
    return 0


def _print_run_summary(s, result, realtime: bool) -> None:
    from orchestrator.run.fleet_run import cpu_bound_hint
    from engine.metrics import summary_table
    m = result.metrics
    print(f"  started {len(s.robots) + 1} processes in {result.startup_s:.2f} s, "
          f"ran in {result.run_s:.2f} s")
    print(summary_table(m))
    if realtime:
        print(f"  missed periods: {m['missed_periods']} of {s.steps * len(s.robots)} robot-"
              f"periods ({m['missed_period_fraction'] * 100:.2f} %); stale inputs "
              f"{m['stale_input_periods']}; late ticks world {m['late_ticks_world']}, robots "
              f"{m['late_ticks_agents']}; message age p50/p99 "
              f"{m['message_age_ms_p50_max']:.2f}/{m['message_age_ms_p99_max']:.2f} ms")
        if "cpu_cores_used" in m:
            machine = m.get("machine_busy")
            print(f"  CPU: the processes kept {m['cpu_cores_used']:.2f} of this machine's "
                  f"{m['cpu_cores']} cores busy" + (f" (the machine: {machine * 100:.0f} %)"
                                                     if machine is not None else ""))
        hint = cpu_bound_hint(m)
        if hint is not None:
            print(f"  note: {hint}")
    for event in result.stats["processes"].get("world", {}).get("events", []):
        what = event["event"].replace("_", " ")
        target = event.get("robot") or "; ".join(
            "{" + ", ".join(c) + "}" for c in event.get("components", []))
        print(f"  step {event['step']}: {what}: {target}")
    for done in result.stats["orchestrator"].get("nemesis", []):
        at = f"step {done['step']}" if "step" in done else "end"
        # a robot that ended by itself is in this log too, with its exit instead of a result
        print(f"  nemesis, {at}: {done['event']} {done['robot']}: "
              f"{done.get('result', done.get('exit', ''))}")
    rejected = sum(row["rejected"] for row in result.stats["links"])
    reasons: dict[str, int] = {}
    for row in result.stats["links"]:
        for reason, n in row.get("rejected_by", {}).items():
            reasons[reason] = reasons.get(reason, 0) + n
    by_reason = ", ".join(f"{r} {n}" for r, n in sorted(reasons.items()))
    print(f"  messages: {sum(row['received'] for row in result.stats['links'])} received, "
          f"{rejected} rejected{f' ({by_reason})' if by_reason else ''} (stats.json)")


def _cmd_run(args: argparse.Namespace) -> int:
    from orchestrator.outputs.results import read_trajectory
    from protocol.scenario.checks import check_run_memory
    from protocol.shell import interrupt_on_signals

    s = load_scenario(args.config, args.overrides)
    check_run_memory(s, args.max_memory, str(args.config))
    _print_warnings(s)
    if args.zenoh_config is not None:
        from protocol.session.transport import check_user_config
        problem = check_user_config(args.zenoh_config)
        if problem:
            print(f"fleet run: error: --zenoh-config {args.zenoh_config}: {problem}",
                  file=sys.stderr)
            return EXIT_CONFIG_ERROR
    hosts = None
    if args.hosts:
        from orchestrator.hosts.client import RemoteHost
        names = [h.strip() for h in args.hosts.split(",") if h.strip()]
        try:
            hosts = {n: RemoteHost(n) for n in names}
        except ValueError as err:
            print(f"fleet run: error: --hosts: {err}", file=sys.stderr)
            return EXIT_CONFIG_ERROR
        if not args.connect:
            print("fleet run: error: --hosts needs --connect (each host daemon's endpoint)",
                  file=sys.stderr)
            return EXIT_CONFIG_ERROR
    elif s.placement:
        print("fleet run: error: the scenario has a placement: run it with --hosts",
              file=sys.stderr)
        return EXIT_CONFIG_ERROR
    if args.secure and args.insecure:
        print("fleet run: error: --secure and --insecure exclude each other", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    hold_at = args.hold_at
    if args.pace and args.realtime:
        print("fleet run: error: --pace paces a lockstep run; a realtime run is at real time "
              "already", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    if not (args.pace == 0 or 0.001 <= args.pace <= 1000):
        print(f"fleet run: error: --pace {args.pace:g}: give 0 (as fast as it can) or a "
              f"number from 0.001 to 1000", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    if (args.hold or hold_at is not None) and args.realtime:
        print("fleet run: error: --hold/--hold-at hold a lockstep run; a realtime run follows "
              "the wall clock", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    if hold_at is not None and not 0 <= hold_at < s.steps:
        print(f"fleet run: error: --hold-at {hold_at}: the run has steps 0 to {s.steps - 1}",
              file=sys.stderr)
        return EXIT_CONFIG_ERROR
    secure = args.secure or (hosts is not None and not args.insecure)
    if hosts is not None and not secure:
        print("fleet run: warning: --insecure: the processes listen on their hosts' addresses "
              "without TLS; anyone who reaches them reads every message", file=sys.stderr)
    if secure and args.certs is None:
        print("fleet run: error: " + ("a run on several hosts is secure by default: " if
              hosts and not args.secure else "--secure ") + "needs --certs DIR (made by "
              "`fleet certs`); pass --insecure to run the plain topology across hosts",
              file=sys.stderr)
        return EXIT_CONFIG_ERROR
    if hosts is not None and not secure and args.listen is None:
        print("fleet run: error: --hosts --insecure needs --listen (this machine's endpoint "
              "the hosts' processes connect to)", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    if hosts is not None and secure and args.listen is not None:
        print("fleet run: error: a secure run listens nowhere on this machine: drop --listen "
              "(the hosts' routers carry the run)", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    if secure and args.zenoh_config is not None:
        print("fleet run: error: --zenoh-config does not go with a secure run (its processes' "
              "configs are made from the certificates)", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    from world.process import world_kernels_cached
    if not world_kernels_cached() and not args.quiet:
        print("fleet run: the world compiles its kernels on this first run (~30 s, once)",
              file=sys.stderr, flush=True)
    interrupt_on_signals()
    out = args.out or default_run_folder(s.name, args.overrides)
    mode = "realtime" if args.realtime else "lockstep"
    if not args.quiet:
        print(f"fleet run: {s.name}: {len(s.robots)} robot processes + world, {mode}, "
              f"{s.steps} steps  ->  {out}", flush=True)
    from orchestrator.run.fleet_run import DashboardOptions
    dashboard = None
    if args.dashboard or args.web:
        dashboard = DashboardOptions(web=args.web, native=args.dashboard,
                                     web_port=args.web_port, grpc_port=args.grpc_port,
                                     bind=args.bind)
        if args.dashboard and not args.web:
            from orchestrator.outputs.viewer import has_display
            if not has_display():
                print("fleet run: no display for the native viewer; the run goes on "
                      "(use --web to watch in a browser)", file=sys.stderr)
        if args.web:
            print(f"  dashboard: {dashboard.url}", flush=True)

    def outputs(folder: Path, result) -> None:
        """The summary, then the recording and figures, into the run's folder before it is
        put in place."""
        if not args.quiet:
            _print_run_summary(s, result, args.realtime)
        _write_outputs(folder, s, read_trajectory(folder), result.stats["run"], args)

    from orchestrator.run.hold import HoldSwitch
    hold = HoldSwitch(hold_at, args.hold)   # realtime too: a SIGUSR1 is answered, not fatal
    hold.install()
    try:
        return _run_and_report(s, out, args, dashboard, outputs, hosts, secure, hold)
    finally:
        hold.uninstall()


def _run_and_report(s, out: Path, args: argparse.Namespace, dashboard, outputs, hosts,
                    secure: bool, hold) -> int:
    from orchestrator.run.fleet_run import FleetError, FleetInterrupted, run_fleet
    try:
        result = run_fleet(s, out, realtime=args.realtime, zenoh_config=args.zenoh_config,
                           start_timeout=args.start_timeout, show_progress=not args.quiet,
                           dashboard=dashboard, extra_outputs=outputs, hosts=hosts,
                           listen=args.listen, connect=args.connect,
                           certs=args.certs if secure else None, hold=hold, pace=args.pace)
    except FleetError as err:
        print(f"fleet run: error: {err}", file=sys.stderr)
        if err.saved:
            print(f"fleet run: {err.saved}", file=sys.stderr)
        return 1
    except FleetInterrupted as err:
        print(f"fleet run: interrupted; every process was stopped; {err.saved}",
              file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("fleet run: interrupted again; every process was killed at once; the run's "
              "results were not completed (no status.json)", file=sys.stderr)
        return 130
    try:
        if result.dashboard is not None:
            print(f"  dashboard still serving at {dashboard.url}  (Ctrl-C to stop)", flush=True)
            while result.dashboard.poll() is None:
                time.sleep(0.2)
    except KeyboardInterrupt:       # the run is complete: leaving its dashboard is no failure
        print("fleet run: stopped serving the dashboard", file=sys.stderr)
    finally:
        if result.dashboard is not None:
            from orchestrator.run.processes import stop_all
            stop_all([result.dashboard], grace_s=0.0)
    if args.quiet:                  # otherwise the summary table has said them
        for warning in result.metrics["warnings"]:
            print(f"warning: {warning}", file=sys.stderr)
    return 0


def _executor_client(executor: str):
    """None for `local`; for dask://HOST:PORT a connected distributed.Client."""
    if executor == "local":
        return None
    if not executor.startswith("dask://") or not executor[len("dask://"):]:
        raise ScenarioError("--executor", f"{executor!r} is neither local nor dask://HOST:PORT")
    try:
        from distributed import Client
    except ImportError:
        raise ScenarioError("--executor", "a Dask cluster needs the distributed package: pip "
                            "install 'formation-lab[cluster]'") from None
    address = "tcp://" + executor[len("dask://"):]
    try:
        return Client(address, timeout=30)
    except (OSError, TimeoutError) as err:
        raise ScenarioError("--executor", f"no Dask scheduler answers at {address}: "
                            f"{err}") from None


def _cmd_experiment(args: argparse.Namespace) -> int:
    from orchestrator.experiments.experiment import (ExperimentInterrupted, completed_row, expand,
                                         load_experiment, run_experiment, select_runs)
    from protocol.shell import interrupt_on_signals
    exp = load_experiment(args.file, args.overrides)
    engine = args.engine or exp.engine
    out = args.out or Path("runs") / "experiments" / exp.name
    specs = select_runs(expand(exp), args.only, str(args.file))
    if args.dry_run:
        print(f"fleet experiment: {exp.name}: {len(specs)} runs ({engine} engine)  ->  {out}  "
              "(dry run: nothing is run)")
        for spec in specs:
            skipped = args.resume and completed_row(spec, out / "runs" / spec.label, engine,
                                                    exp.metrics) is not None
            print(f"  {spec.label}{'  (completed: skipped by --resume)' if skipped else ''}")
        return 0
    if not args.quiet:
        print(f"fleet experiment: {exp.name}: {len(specs)} runs ({engine} engine)  ->  {out}",
              flush=True)
    client = _executor_client(args.executor)
    interrupt_on_signals()
    started = time.monotonic()
    try:
        rows = run_experiment(exp, out, workers=args.workers, engine=args.engine,
                              progress=not args.quiet, only=args.only, resume=args.resume,
                              executor=client.get_executor() if client else None)
    except ExperimentInterrupted as err:
        print(f"fleet experiment: interrupted after {err.done} of {err.total} runs; "
              f"{out / 'results.csv'} holds them; run again with --resume to go on",
              file=sys.stderr)
        return 130
    finally:
        if client is not None:
            client.close()
    failed = sum(any(k.startswith("check.") and v is False for k, v in r.items()) for r in rows)
    if not args.quiet:
        print(f"  {len(rows)} runs in {time.monotonic() - started:.1f} s; {failed} with a failed "
              f"property; results.csv, plots/ in {out}")
    return 0


def _cmd_certs(args: argparse.Namespace) -> int:
    from orchestrator.security.certs import (HOSTS_FOLDER, LOCAL_HOST, ORCHESTRATOR_FOLDER, CertsError,
                                    make_certs, parse_addresses)
    from protocol.wire.keys import HOST_NAME_PATTERN
    s = load_scenario(args.scenario, args.overrides)
    hosts = [h.strip() for h in (args.hosts or LOCAL_HOST).split(",") if h.strip()]
    bad = [h for h in hosts if not HOST_NAME_PATTERN.fullmatch(h)]
    if bad or len(set(hosts)) != len(hosts):
        print(f"fleet certs: error: --hosts {args.hosts}: distinct names of [a-z0-9_-]",
              file=sys.stderr)
        return EXIT_CONFIG_ERROR
    placement = None
    if args.hosts is not None:          # the machines' own folders, placed as the run will be
        from orchestrator.run.fleet_run import FleetError, place
        try:
            placement = place(s, hosts, dict(s.placement), list(s.robot_ids))
        except FleetError as err:
            print(f"fleet certs: error: {err}", file=sys.stderr)
            return EXIT_CONFIG_ERROR
    try:
        written = make_certs(args.dir, s.robot_ids, hosts, parse_addresses(args.address, hosts),
                             force=args.force, placement=placement)
    except CertsError as err:
        print(f"fleet certs: error: {err}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    print(f"fleet certs: {len(written) // 2} identities in {args.dir} (CA fleet-ca; "
          f"{len(s.robots)} robots, world, dashboard, orchestrator, "
          f"{', '.join('host-' + h for h in hosts)}); keep fleet-ca.key off the hosts")
    if placement is not None:
        order = {p: i for i, p in enumerate(s.robot_ids)}
        for h in hosts:
            on = sorted((p for p, where in placement.items() if where == h),
                        key=lambda p: (order.get(p, len(order)), p))
            print(f"  {args.dir / HOSTS_FOLDER / h}: for host {h} ({', '.join(on) or 'none'}, "
                  f"host-{h})")
        print(f"  {args.dir / ORCHESTRATOR_FOLDER}: for the orchestrator's machine\n"
              f"Copy each folder to its machine only: a host holds the keys of what runs "
              f"there, not the fleet's. They follow --hosts {','.join(hosts)} in this order and "
              f"the scenario's placement: `fleet run --hosts` must be given the same.")
    return 0


def _cmd_hosts(args: argparse.Namespace) -> int:
    from orchestrator.hosts.client import HostError, RemoteHost
    from protocol.wire import keys
    from protocol.session.tls_files import Tls, TlsFilesError
    from protocol.session.transport import Transport, secure_peer_config, session_config
    if args.certs is not None:       # secure daemons answer an orchestrator's certificate only
        tls = Tls.of(args.certs, keys.ORCHESTRATOR)
        try:
            tls.check()
        except TlsFilesError as err:
            print(f"fleet hosts: error: {err}", file=sys.stderr)
            return 2
        config = secure_peer_config(args.connect, tls)
    else:
        config = session_config([], args.connect)
    with Transport(config, None, exact_keys=args.certs is not None) as transport:
        # a liveliness subscriber (with history) hears every router it is connected to; a
        # liveliness query goes to one of them only
        from protocol.session.transport import LivelinessChange
        transport.watch_liveliness(keys.all_hosts())
        deadline = time.monotonic() + args.timeout
        names: set[str] = set()
        while time.monotonic() < deadline:
            item = transport.poll(max(0.0, deadline - time.monotonic()))
            if isinstance(item, LivelinessChange):
                (names.add if item.alive else names.discard)(keys.last_chunk(item.key))
        if not names:
            print(f"no host answered through {', '.join(args.connect)}", file=sys.stderr)
            return 1
        for name in sorted(names):
            host = RemoteHost(name)
            host.attach(transport)
            try:
                hello = host.hello()
            except HostError as err:
                print(f"{name}: {err}")
                continue
            runs = "; ".join(f"{run}: {', '.join(p) or 'nothing running'}"
                             for run, p in hello["runs"].items()) or "no run"
            print(f"{name}  address {hello['address']}  ports {hello['ports'][0]}-"
                  f"{hello['ports'][1]}  pid {hello['pid']}  "
                  f"{'secure' if hello.get('secure') else 'plain'}  {runs}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from orchestrator.outputs.results import read_run, write_figures_files
    s, arrays = read_run(args.run_dir)
    for path in write_figures_files(s, arrays, args.run_dir / "figures"):
        print(path)
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from orchestrator.outputs.results import read_run, write_recording_file
    from orchestrator.outputs.viewer import replay
    from protocol.shell import interrupt_on_signals
    s, arrays = read_run(args.run_dir)
    interrupt_on_signals()
    if args.save is not None:
        write_recording_file(args.save, s, arrays, f"replay-{args.run_dir.name}")
        print(f"fleet replay: wrote {args.save}")
        if not args.web:
            return 0
    return replay(s, arrays, args.run_dir.name, save=None, web=args.web,
                  web_port=args.web_port, grpc_port=args.grpc_port, bind=args.bind)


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
    handlers = {"check": _cmd_check, "sim": _cmd_sim, "run": _cmd_run, "report": _cmd_report,
                "experiment": _cmd_experiment, "hosts": _cmd_hosts, "certs": _cmd_certs,
                "generate": _cmd_generate,
                "replay": _cmd_replay}
    try:
        return handlers[args.command](args)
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


if __name__ == "__main__":
    sys.exit(main())
