"""`fleet run`: the scenario as a fleet of processes, its options checked before anything starts."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from orchestrator.cli.common import (add_output_args, add_scenario_args, default_run_folder,
                                     planned_points, print_warnings, write_outputs)
from protocol.shell import EXIT_CONFIG_ERROR
from protocol.scenario.loading import load_scenario


def add_run(sub: Any) -> None:
    """`fleet run`."""
    run = sub.add_parser("run", help="run a scenario as a fleet of processes over Zenoh",
                         description="Spawn a world process and one process per robot, connected "
                         "over Zenoh on loopback; run the scenario in lockstep (deterministic, "
                         "equal to `fleet sim`) or in real time; collect trajectory.npz, "
                         "metrics.json, stats.json and logs/ in the run folder.")
    add_scenario_args(run)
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
    bodies = run.add_argument_group("robots over ROS 2")
    bodies.add_argument("--world", choices=("simulated", "ros2"), default="simulated",
                        help="who moves the robots: the world's own unicycles (default), or "
                             "ros2: robots (or a simulator such as `fleet ros2-sim`) over ROS "
                             "2, their odometry in and velocity commands out, the scenario's "
                             "`ros2` section naming the topics; realtime unless --lockstep "
                             "(needs the [ros2] extra)")
    from orchestrator.cli.common import add_ros2_publish_arg
    add_ros2_publish_arg(bodies, live=True)
    bodies.add_argument("--lockstep", action="store_true",
                        help="with --world ros2: step by step against `fleet ros2-sim "
                             "--lockstep` (each step waits for the odometry stamped with it)")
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
    add_output_args(run)
    live = run.add_argument_group("live dashboard")
    live.add_argument("--dashboard", action="store_true",
                      help="open the native Rerun viewer (where there is a display; a run "
                           "without one goes on and says so)")
    live.add_argument("--web", action="store_true",
                      help="serve the Rerun web viewer on localhost during the run and after "
                           "it, until Ctrl-C; it opens at the run's live end and follows it")
    live.add_argument("--web-port", type=int, default=9090, help="web viewer port (9090)")
    live.add_argument("--grpc-port", type=int, default=9876, help="Rerun gRPC port (9876)")
    live.add_argument("--bind", default="127.0.0.1",
                      help="address the dashboard's servers bind (127.0.0.1)")


def _print_run_summary(s, result, realtime: bool) -> None:
    from orchestrator.run.stats import cpu_bound_hint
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
        why = f" ({event['why']})" if event.get("why") else ""
        print(f"  step {event['step']}: {what}: {target}{why}")
    bodies = result.stats["processes"].get("world", {}).get("bodies", {})
    for slow in bodies.get("odometry_slow", []):
        print(f"  note: {slow['robot']}'s odometry on {slow['topic']} came at {slow['hz']:g} Hz, "
              f"slower than the run's {slow['needed_hz']:g} Hz steps")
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


def _hosts_of(args: argparse.Namespace) -> dict[str, Any] | None:
    """The remote hosts named by --hosts (None: this machine); ValueError for a bad name."""
    if not args.hosts:
        return None
    from orchestrator.hosts.client import RemoteHost
    names = [h.strip() for h in args.hosts.split(",") if h.strip()]
    return {n: RemoteHost(n) for n in names}


def _options_problem(args: argparse.Namespace, s: Any, hosts: dict[str, Any] | None,
                     secure: bool, realtime: bool) -> str | None:
    """What makes the options impossible together, said as the error line says it."""
    if args.zenoh_config is not None:
        from protocol.session.transport import check_user_config
        problem = check_user_config(args.zenoh_config)
        if problem:
            return f"--zenoh-config {args.zenoh_config}: {problem}"
    if hosts is not None and not args.connect:
        return "--hosts needs --connect (each host daemon's endpoint)"
    if hosts is None and s.placement:
        return "the scenario has a placement: run it with --hosts"
    if args.secure and args.insecure:
        return "--secure and --insecure exclude each other"
    return (_bodies_problem(args, s) or _pacing_problem(args, s, realtime)
            or _security_problem(args, hosts, secure))


def _is_realtime(args: argparse.Namespace) -> bool:
    """Whether the run follows the wall clock: `--realtime`, or a ROS 2 world that is not
    `--lockstep` (robots over ROS 2 move in real time unless a stand-in steps with the run)."""
    return args.realtime or (args.world == "ros2" and not args.lockstep)


def _bodies_problem(args: argparse.Namespace, s: Any) -> str | None:
    """--world ros2, --ros2-publish and --lockstep."""
    if args.lockstep and args.realtime:
        return "--lockstep and --realtime exclude each other"
    from ros2.node import ros2_missing, ros2_security_problem
    for flag, asked in (("--ros2-publish", args.ros2_publish),
                        ("--world ros2", args.world == "ros2")):
        if asked and (problem := ros2_missing() or ros2_security_problem()) is not None:
            return f"{flag}: {problem}"
    if args.world == "ros2" and args.lockstep:
        from protocol.scenario.sections.ros2 import lockstep_problem, ros2_of
        return lockstep_problem(ros2_of(s))
    return None


def _pacing_problem(args: argparse.Namespace, s: Any, realtime: bool) -> str | None:
    """--pace, --hold and --hold-at: a lockstep run's, within its steps."""
    if args.pace and realtime:
        return "--pace paces a lockstep run; a realtime run is at real time already"
    if not (args.pace == 0 or 0.001 <= args.pace <= 1000):
        return (f"--pace {args.pace:g}: give 0 (as fast as it can) or a number from 0.001 to "
                f"1000")
    if (args.hold or args.hold_at is not None) and realtime:
        return "--hold/--hold-at hold a lockstep run; a realtime run follows the wall clock"
    if args.hold_at is not None and not 0 <= args.hold_at < s.steps:
        return f"--hold-at {args.hold_at}: the run has steps 0 to {s.steps - 1}"
    return None


def _security_problem(args: argparse.Namespace, hosts: dict[str, Any] | None,
                      secure: bool) -> str | None:
    if secure and args.certs is None:
        return (("a run on several hosts is secure by default: " if hosts and not args.secure
                 else "--secure ") + "needs --certs DIR (made by `fleet certs`); pass "
                "--insecure to run the plain topology across hosts")
    if hosts is not None and not secure and args.listen is None:
        return ("--hosts --insecure needs --listen (this machine's endpoint the hosts' "
                "processes connect to)")
    if hosts is not None and secure and args.listen is not None:
        return ("a secure run listens nowhere on this machine: drop --listen (the hosts' "
                "routers carry the run)")
    if secure and args.zenoh_config is not None:
        return ("--zenoh-config does not go with a secure run (its processes' configs are "
                "made from the certificates)")
    return None


def _dashboard_of(args: argparse.Namespace) -> Any:
    """The live dashboard asked for (None: none), said where to see it."""
    if not (args.dashboard or args.web):
        return None
    from orchestrator.run.outcome import DashboardOptions
    dashboard = DashboardOptions(web=args.web, native=args.dashboard, web_port=args.web_port,
                                 grpc_port=args.grpc_port, bind=args.bind)
    if args.dashboard and not args.web:
        from orchestrator.outputs.viewer import has_display
        if not has_display():
            print("fleet run: no display for the native viewer; the run goes on "
                  "(use --web to watch in a browser)", file=sys.stderr)
    if args.web:
        print(f"  dashboard: {dashboard.url}  (the viewer follows the run's live end)",
              flush=True)
    return dashboard


def run(args: argparse.Namespace) -> int:
    from orchestrator.outputs.results import read_trajectory
    from protocol.scenario.preflight import check_run_memory
    from protocol.shell import interrupt_on_signals

    s = load_scenario(args.config, args.overrides)
    check_run_memory(s, args.max_memory, str(args.config),
                     recording_points=planned_points(s, args), figures=not args.no_figures)
    print_warnings(s)
    try:
        hosts = _hosts_of(args)
    except ValueError as err:
        print(f"fleet run: error: --hosts: {err}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    secure = args.secure or (hosts is not None and not args.insecure)
    realtime = _is_realtime(args)        # the one place the clock of the run is decided
    problem = _options_problem(args, s, hosts, secure, realtime)
    if problem is not None:
        print(f"fleet run: error: {problem}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    if hosts is not None and not secure:
        print("fleet run: warning: --insecure: the processes listen on their hosts' addresses "
              "without TLS; anyone who reaches them reads every message", file=sys.stderr)
    if secure and args.world == "ros2":
        print("fleet run: note: --secure covers the Zenoh side only (the fleet's own sessions), "
              "not the ROS 2 topics (see docs/fleet.md#what-ros-2-does-not-protect)",
              file=sys.stderr)
    from world.process import world_kernels_cached
    if not world_kernels_cached() and not args.quiet:
        print("fleet run: the world compiles its kernels on this first run (~30 s, once)",
              file=sys.stderr, flush=True)
    interrupt_on_signals()
    out = args.out or default_run_folder(s.name, args.overrides)
    mode = "realtime" if realtime else "lockstep"
    if not args.quiet:
        world = "ROS 2 world" if args.world == "ros2" else "world"
        print(f"fleet run: {s.name}: {len(s.robots)} robot processes + {world}, {mode}, "
              f"{s.steps} steps  ->  {out}", flush=True)
    dashboard = _dashboard_of(args)

    def outputs(folder: Path, result) -> None:
        """The summary, then the recording and figures, into the run's folder before it is
        put in place."""
        if not args.quiet:
            _print_run_summary(s, result, realtime)
        write_outputs(folder, s, read_trajectory(folder), result.stats["run"], args)

    from orchestrator.run.hold import HoldSwitch
    hold = HoldSwitch(args.hold_at, args.hold)   # realtime too: a SIGUSR1 is answered
    hold.install()
    try:
        return _run_and_report(s, out, args, dashboard, outputs, hosts, secure, hold, realtime)
    finally:
        hold.uninstall()


def _run_and_report(s, out: Path, args: argparse.Namespace, dashboard, outputs, hosts,
                    secure: bool, hold, realtime: bool) -> int:
    from orchestrator.run.outcome import FleetError, FleetInterrupted
    from orchestrator.run.fleet_run import run_fleet
    try:
        result = run_fleet(s, out, realtime=realtime, zenoh_config=args.zenoh_config,
                           start_timeout=args.start_timeout, show_progress=not args.quiet,
                           dashboard=dashboard, extra_outputs=outputs, hosts=hosts,
                           listen=args.listen, connect=args.connect,
                           certs=args.certs if secure else None, hold=hold, pace=args.pace,
                           bodies=args.world, ros2_publish=args.ros2_publish)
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
            print(f"  dashboard still serving at {dashboard.url}  (it opens at the run's end; "
                  "Ctrl-C to stop)", flush=True)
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
