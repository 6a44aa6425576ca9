"""The smaller subcommands: `fleet report`, `replay`, `certs`, `hosts`, and `host`, `agent`,
`world` (processes with their own parsers, listed in `fleet --help`)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from protocol.shell import EXIT_CONFIG_ERROR
from protocol.scenario.errors import ScenarioError
from protocol.scenario.loading import load_scenario


def add_report(sub: Any) -> None:
    """`fleet report`."""
    report = sub.add_parser("report", help="write paper-style figures of a finished run",
                            description="Draw trajectories (real and virtual agents, obstacles), "
                            "the leader's tracking error, consensus errors, v, omega and h per "
                            "robot into DIR/figures/: PNGs, or vectors for a paper (--format pdf "
                            "or svg).")
    report.add_argument("run_dir", type=Path, metavar="DIR", help="a run folder")
    # figures.FORMATS, written out: importing the figures (matplotlib) costs every command
    report.add_argument("--format", choices=("png", "pdf", "svg"), default="png",
                        help="file format of the figures (png)")
    report.add_argument("--dpi", type=int, default=None, metavar="N",
                        help="resolution of a PNG and of a vector figure's images, 30-1200 "
                             "(110)")


def report(args: argparse.Namespace) -> int:
    from orchestrator.outputs.results import read_run, write_figures_files
    from orchestrator.outputs.figures import DPI
    if args.dpi is not None and not 30 <= args.dpi <= 1200:
        raise ScenarioError("--dpi", f"{args.dpi}: give 30 to 1200")
    s, arrays = read_run(args.run_dir)
    for path in write_figures_files(s, arrays, args.run_dir / "figures", fmt=args.format,
                                    dpi=args.dpi or DPI):
        print(path)
    return 0


def add_replay(sub: Any) -> None:
    """`fleet replay`."""
    replay = sub.add_parser("replay", help="log a finished run into the Rerun viewer or a file",
                            description="Log a finished run (trajectory.npz) with the "
                            "dashboard's layout: into an .rrd file (--save), a web viewer on "
                            "localhost (--web, until Ctrl-C), or the native viewer where there "
                            "is a display (default).")
    replay.add_argument("run_dir", type=Path, metavar="DIR", help="a run folder")
    replay.add_argument("--save", type=Path, default=None, metavar="FILE.rrd")
    replay.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 (it opens at the run's end)")
    replay.add_argument("--web-port", type=int, default=9090)
    replay.add_argument("--grpc-port", type=int, default=9876)
    replay.add_argument("--bind", default="127.0.0.1", help="address the servers bind")
    from orchestrator.cli.common import add_ros2_publish_arg
    add_ros2_publish_arg(replay)


def replay(args: argparse.Namespace) -> int:
    from orchestrator.outputs.results import read_run, write_recording_file
    from orchestrator.outputs.viewer import replay
    from protocol.shell import interrupt_on_signals
    s, arrays = read_run(args.run_dir)
    interrupt_on_signals()
    if args.ros2_publish is not None:
        from orchestrator.cli.common import publish_on_ros2
        return publish_on_ros2("replay", s, arrays, args.ros2_publish)
    if args.save is not None:
        write_recording_file(args.save, s, arrays, f"replay-{args.run_dir.name}")
        print(f"fleet replay: wrote {args.save}")
        if not args.web:
            return 0
    return replay(s, arrays, args.run_dir.name, save=None, web=args.web,
                  web_port=args.web_port, grpc_port=args.grpc_port, bind=args.bind)


def add_certs(sub: Any) -> None:
    """`fleet certs`."""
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


def certs(args: argparse.Namespace) -> int:
    from orchestrator.security.certs import (HOSTS_FOLDER, LOCAL_HOST, ORCHESTRATOR_FOLDER, CertsError,
                                    make_certs, parse_addresses)
    from protocol.names import HOST_NAME_PATTERN
    s = load_scenario(args.scenario, args.overrides)
    hosts = [h.strip() for h in (args.hosts or LOCAL_HOST).split(",") if h.strip()]
    bad = [h for h in hosts if not HOST_NAME_PATTERN.fullmatch(h)]
    if bad or len(set(hosts)) != len(hosts):
        print(f"fleet certs: error: --hosts {args.hosts}: distinct names of [a-z0-9_-]",
              file=sys.stderr)
        return EXIT_CONFIG_ERROR
    placement = None
    if args.hosts is not None:          # the machines' own folders, placed as the run will be
        from orchestrator.run.outcome import FleetError
        from orchestrator.run.topology import place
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


def add_hosts(sub: Any) -> None:
    """`fleet hosts`."""
    hosts = sub.add_parser("hosts", help="list the live `fleet host` daemons",
                           description="List the `fleet host` daemons reachable through the "
                           "given endpoints: name, address, pid and the runs they hold.")
    hosts.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                       help="a host daemon's endpoint (repeatable)")
    hosts.add_argument("--timeout", type=float, default=2.0, metavar="S")
    hosts.add_argument("--certs", type=Path, default=None, metavar="DIR",
                       help="reach secure daemons (tls/ endpoints) with the orchestrator's "
                            "certificate from this folder")


def hosts(args: argparse.Namespace) -> int:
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


def add_host(sub: Any) -> None:
    """`fleet host` (its own parser, shown here)."""
    from orchestrator.hosts.daemon import build_parser as host_parser
    sub.add_parser("host", help="a daemon that runs fleet processes on this machine for "
                   "`fleet run --hosts`", parents=[host_parser()], add_help=False,
                   description=host_parser().description)


def add_processes(sub: Any) -> None:
    """`fleet agent`, `fleet world` (their own parsers, shown here)."""
    from agent.__main__ import build_parser as agent_parser
    from world.__main__ import build_parser as world_parser
    sub.add_parser("agent", help="one robot process (normally started by `fleet run`)",
                   parents=[agent_parser()], add_help=False,
                   description=agent_parser().description)
    sub.add_parser("world", help="the world process (normally started by `fleet run`)",
                   parents=[world_parser()], add_help=False,
                   description=world_parser().description)

