"""`fleet host`: a daemon per machine that starts and signals fleet processes for orchestrators.

It announces itself with a liveliness token (`fleet/hosts/<name>`) and answers requests on
`fleet/hosts/<name>/rpc` (Zenoh queries; msgpack maps with a version and an `op`):

| op | request | reply |
|---|---|---|
| `hello` | | name, address, port range, pid, runs and what they run |
| `time` | | t1, t2: this host's wall clock when the query arrived and when answered |
| `reserve` | run, names | an endpoint of this host (address, a free port of its range) per name |
| `spawn` | run, spec (a `ProcessSpec`), key | pid |
| `signal` | run, name, signal (kill, stop, cont, term) | state |
| `state` | run, name | state (R, S, T, Z or None), exit code, pid |
| `fetch` | run, name, what (log, restart_log, trajectory, world_stats, journal) | data |
| `check_identities` | names (secure hosts only) | this host has each one's certificate and key |
| `router` | run, rules, connect (secure hosts only) | this host's router for the run is up |
| `router_stop` | run (secure hosts only) | that router stopped; what its rules denied |
| `teardown` | run | every process of the run stopped; its folder removed |

Every request is a typed record (`orchestrator.hosts.requests`), refused by its length before it
is decoded and decoded strictly; a run reserved here that does not start in time is torn down,
one client may hold only so many such runs, and every refusal is a line on stderr naming the
peer (`orchestrator.hosts.limits`).

A secure host (`fleet host --certs DIR`): the daemon's own session is a router with an mTLS-only
listener and fixed rules (only an `orchestrator` certificate may make requests here, see
`protocol.session.access_rules.daemon_access_control`). For each run it starts a router of that run
(`router`: the rules the orchestrator made from the scenario, this host's certificate, a port
of its range, dialling the other hosts' run routers): the run's processes on this host are its
clients over mutual TLS, listen nowhere, and get their certificate and key from this host's
own folder (keys never travel). The rules of a run name its exact keys, and Zenoh takes a
router's rules when it opens, so a long-lived daemon cannot hold them itself.

A host builds every command line itself from the typed spec (`orchestrator.run.process_spec`): it
never runs a shell, a command line or a path it was sent. The processes it starts get the run
key on their standard input, listen on the endpoint it reserved for them, ask the orchestrator
for their parameters over Zenoh and keep their files (logs, the world's results) in the host's
own folder, from which the orchestrator fetches them. Everything of a run is torn down when
that run's orchestrator disappears (its liveliness token goes) and everything on SIGTERM or
SIGINT; the processes themselves also leave when the host goes (they watch their parent).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack

from orchestrator.hosts.limits import HostLimits, Peer, RefusalLog, peer_of
from orchestrator.hosts.requests import RPC_VERSION as RPC_VERSION  # re-exported, as before
from orchestrator.hosts.requests import (CheckIdentities, Fetch, Request, RequestError, Reserve,
                                         Router, RouterStop, Signal, Spawn, State, Teardown,
                                         op_of, peek_op, read_request)
from orchestrator.run.processes import LocalHost, ProcessHandle, describe_exit, stop_all
from orchestrator.run.process_spec import ENDPOINT_PATTERN, ProcessSpec, SpecError
from protocol.wire import keys
from protocol.names import HOST_NAME_PATTERN
from protocol.session.tls_files import CA_NAME, Tls, TlsFilesError

SIGNALS = {"kill": signal.SIGKILL, "stop": signal.SIGSTOP, "cont": signal.SIGCONT,
           "term": signal.SIGTERM}
FETCHABLE = {"log": "logs/{name}.log", "restart_log": "logs/{name}.restart.log",
             "trajectory": "world/trajectory.npz", "world_stats": "world/stats/world.json",
             "journal": "world/trajectory.journal"}
"""What the orchestrator may fetch, as paths inside the run's folder (never a path it sends)."""
MAX_FETCH_BYTES = 1 << 30
ZENOH_MESSAGE_FACTOR = 4
"""A plain host's Zenoh session drops a message longer than this many times the longest
request, unanswered (`daemon_config`); a request up to that is refused with a reply."""


def usage_of(pid: int) -> dict[str, float]:
    """CPU time [s] and peak resident memory [MB] of a live process on this host (empty when
    /proc cannot tell)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        ticks = os.sysconf("SC_CLK_TCK")
        usage = {"cpu_s": (int(fields[11]) + int(fields[12])) / ticks}
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                usage["max_rss_mb"] = int(line.split()[1]) / 1024
        return usage
    except (OSError, IndexError, ValueError):
        return {}


@dataclass
class RunOnHost:
    folder: Path
    client: str
    """Who reserved it first (`orchestrator.hosts.limits.Peer.client`)."""
    reserved_at: float
    """time.monotonic() of that reserve [s]."""
    started: bool = False
    """A process (or a secure run's router) was started for it: it no longer expires."""
    endpoints: dict[str, str] = field(default_factory=dict)
    processes: dict[str, list[ProcessHandle]] = field(default_factory=dict)
    """Every process started per name, the newest last (a restarted robot has two)."""
    robots: LocalHost = field(default_factory=LocalHost)
    """Starts this run's robots here: forked from its launcher (`orchestrator.run.launcher`)."""
    router: Any = None
    """A secure run's router on this host (`orchestrator.security.secure_run.LocalRouter`)."""


def parse_ports(text: str) -> range:
    try:
        low, _, high = text.partition("-")
        ports = range(int(low), int(high or low) + 1)
    except ValueError:
        raise ValueError(f"--ports {text!r}: expected LOW-HIGH, e.g. 17000-17999") from None
    if not ports or ports.start < 1024 or ports.stop > 65536:
        raise ValueError(f"--ports {text!r}: a non-empty range within 1024-65535")
    return ports


ROUTER = "router"
"""The name a secure run's router has among a run's endpoints on a host."""


class HostDaemon:
    def __init__(self, name: str, address: str, ports: range, workdir: Path,
                 certs: Path | None = None, limits: HostLimits = HostLimits()) -> None:
        self.certs = certs
        """A secure host: the certificate folder (its own identity, those of the processes
        it may start, the fleet CA)."""
        self.name = name
        self.address = address
        self.ports = ports
        self.workdir = workdir
        self.limits = limits
        self.runs: dict[str, RunOnHost] = {}
        self.lock = threading.Lock()
        self.torn_down: list[str] = []
        self.expired: dict[str, None] = {}
        """Runs whose reservation expired, the latest 1000 (for the refusal of a late spawn)."""
        self.refusals = RefusalLog(name)
        self.linked: Callable[[str], list[str]] = lambda zid: []
        """The remote ends of session `zid`'s links here (`Transport.linked`, set by `serve`)."""

    # --- requests (Zenoh's thread) ------------------------------------------------------------

    def answer(self, _key: str, payload: bytes | None, size: int | None = None,
               source: str | None = None) -> bytes:
        """The reply to one request: `payload` None when it is longer than this host takes
        (`size` bytes, never copied), `source` the zid its source info names, if any."""
        peer = peer_of(source, self.linked)
        try:
            request = read_request(payload, len(payload or b"") if size is None else size,
                                   self.limits, self.certs is not None)
            with self.lock:
                reply = {"ok": True, **getattr(self, f"op_{op_of(request)}")(request, peer)}
        except (RequestError, SpecError) as err:
            reply = {"ok": False, "error": str(err)}
        except (ValueError, TypeError) as err:
            reply = {"ok": False, "error": f"malformed request: {err}"}
        except OSError as err:
            reply = {"ok": False, "error": f"{err.filename or ''}: {err.strerror}"}
        if not reply["ok"]:
            self.refusals.refused(peer, peek_op(payload), reply["error"])
        return msgpack.packb(reply, use_bin_type=True)

    def _run(self, run: str) -> RunOnHost:
        if run not in self.runs:
            late = (f" (its reservation expired: not started within "
                    f"{self.limits.reservation_timeout_s:g} s)" if run in self.expired else "")
            raise RequestError(f"run {run}: nothing of it on this host{late}")
        return self.runs[run]

    def _process(self, request: Signal | State) -> tuple[RunOnHost, str, ProcessHandle]:
        on_host = self._run(request.run)
        if request.name not in on_host.processes:
            raise RequestError(f"name: no process {request.name!r} of this run here")
        return on_host, request.name, on_host.processes[request.name][-1]

    def op_hello(self, _request: Request, _peer: Peer) -> dict[str, Any]:
        return {"name": self.name, "address": self.address, "pid": os.getpid(),
                "secure": self.certs is not None,
                "ports": [self.ports.start, self.ports.stop - 1],
                "runs": {run: sorted(n for n, ps in r.processes.items()
                                     if ps[-1].poll() is None) for run, r in self.runs.items()}}

    def op_time(self, _request: Request, _peer: Peer) -> dict[str, Any]:
        t1 = time.time()
        return {"t1": t1, "t2": time.time()}

    def op_reserve(self, request: Reserve, peer: Peer) -> dict[str, Any]:
        run = request.run
        if run not in self.runs:
            waiting = sum(1 for r in self.runs.values()
                          if r.client == peer.client and not r.started)
            if waiting >= self.limits.max_reservations:
                raise RequestError(f"{waiting} runs of this client reserved here and not "
                                   f"started: at most {self.limits.max_reservations} (each "
                                   f"expires {self.limits.reservation_timeout_s:g} s after "
                                   f"its reserve)")
        on_host = self.runs.get(run) or RunOnHost(self.workdir / run, peer.client,
                                                  time.monotonic())
        taken = {int(e.rsplit(":", 1)[1]) for r in self.runs.values() for e in r.endpoints.values()}
        scheme = "tls" if self.certs is not None else "tcp"
        for name in request.names:
            if name in on_host.endpoints:
                continue
            port = next((p for p in self.ports if p not in taken and self._free(p)), None)
            if port is None:     # a new run gets nothing; one reserved before keeps its own
                raise RequestError(f"no free port left in {self.ports.start}-"
                                   f"{self.ports.stop - 1}")
            taken.add(port)
            on_host.endpoints[name] = f"{scheme}/{self.address}:{port}"
        if run not in self.runs:
            (on_host.folder / "logs").mkdir(parents=True, exist_ok=True)
            (on_host.folder / "world").mkdir(exist_ok=True)
            self.runs[run] = on_host
        return {"endpoints": {n: on_host.endpoints[n] for n in request.names}}

    def _free(self, port: int) -> bool:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind((self.address, port))
            except OSError:
                return False
        return True

    def op_spawn(self, request: Spawn, _peer: Peer) -> dict[str, Any]:
        run, on_host = request.run, self._run(request.run)
        spec = ProcessSpec.from_wire(request.spec)
        if spec.run != run:
            raise RequestError("spec.run: not this run")
        earlier = on_host.processes.get(spec.name, [])
        if earlier and earlier[-1].poll() is None:
            raise RequestError(f"{spec.name}: already running (pid {earlier[-1].pid})")
        own = {"out": str(on_host.folder / ("world" if spec.role == "world" else "logs"))}
        if self.certs is not None:
            # a client of this host's run router, with its identity's files from this host
            router = on_host.router.endpoint if on_host.router is not None else None
            if not spec.secure or router is None or spec.connect != (router,):
                raise RequestError(f"{spec.name}: a secure host starts only clients of its "
                                   f"run's router ({router or 'not started'})")
            tls = Tls.of(self.certs, spec.name)
            try:
                tls.check()
            except TlsFilesError as err:
                raise RequestError(f"certificate of {spec.name} on host {self.name}: "
                                   f"{err}") from None
            own.update(tls_ca=str(tls.ca), tls_cert=str(tls.cert), tls_key=str(tls.key))
        else:
            if spec.secure:
                raise RequestError("this host is not secure (start it with --certs)")
            if spec.name not in on_host.endpoints:
                raise RequestError(f"{spec.name}: no endpoint reserved for it")
            own["listen"] = on_host.endpoints[spec.name]
        spec = ProcessSpec(**{**spec.__dict__, **own})
        log = on_host.folder / "logs" / (f"{spec.name}.restart.log" if spec.join
                                         else f"{spec.name}.log")
        process = on_host.robots.spawn(spec, log, request.key)
        on_host.processes.setdefault(spec.name, []).append(process)
        on_host.started = True
        print(f"host {self.name}: run {run}: started {spec.name} (pid {process.pid})",
              flush=True)
        return {"pid": process.pid, "endpoint": spec.listen}

    def op_signal(self, request: Signal, _peer: Peer) -> dict[str, Any]:
        _, name, process = self._process(request)
        sig = SIGNALS.get(request.signal)
        if sig is None:
            raise RequestError(f"signal: one of {', '.join(SIGNALS)}")
        process.send_signal(sig)
        if sig == signal.SIGKILL:
            process.wait(2.0)
        return {"state": process.state(), "exit": process.poll()}

    def op_state(self, request: State, _peer: Peer) -> dict[str, Any]:
        _, _, process = self._process(request)
        return {"state": process.state(), "exit": process.poll(), "pid": process.pid,
                **usage_of(process.pid)}

    def op_fetch(self, request: Fetch, _peer: Peer) -> dict[str, Any]:
        on_host = self._run(request.run)
        what, name = request.what, request.name
        if what not in FETCHABLE:
            raise RequestError(f"what: one of {', '.join(FETCHABLE)}")
        path = on_host.folder / FETCHABLE[what].format(name=name)
        if not path.is_file():
            return {"data": None}
        if path.stat().st_size > MAX_FETCH_BYTES:
            raise RequestError(f"{what} of {name}: larger than {MAX_FETCH_BYTES} bytes")
        return {"data": path.read_bytes()}

    def op_check_identities(self, request: CheckIdentities, _peer: Peer) -> dict[str, Any]:
        """Before anything of a secure run starts: this host has the certificate and key of
        every process placed on it (the first problem names the file on this host)."""
        if self.certs is None:
            raise RequestError("this host is not secure (start it with --certs)")
        for name in request.names:
            try:
                Tls.of(self.certs, name).check()
            except TlsFilesError as err:
                # a machine's own folder (`fleet certs --hosts`, no CA key in it) holds the
                # files of one placement: one missing is most likely placed elsewhere
                files = Tls.of(self.certs, name)
                hint = (" (is this host's folder from `fleet certs --hosts` with the hosts in "
                        "another order, or another scenario?)"
                        if files.ca.exists() and not (files.cert.exists() and files.key.exists())
                        and not (self.certs / f"{CA_NAME}.key").exists() else "")
                raise RequestError(f"certificate of {name} on host {self.name}: "
                                   f"{err}{hint}") from None
        return {}

    def op_router(self, request: Router, _peer: Peer) -> dict[str, Any]:
        """Start this host's router of a secure run (once): the orchestrator's rules, this
        host's certificate, the endpoint reserved for it, the other hosts' routers to dial."""
        from orchestrator.security.secure_run import LocalRouter, SecureRunError
        from orchestrator.security.certs import host_identity
        if self.certs is None:
            raise RequestError("this host is not secure (start it with --certs)")
        run, on_host = request.run, self._run(request.run)
        if on_host.router is not None:
            raise RequestError(f"run {run}: its router is already up")
        endpoint = on_host.endpoints.get(ROUTER)
        if endpoint is None:
            raise RequestError(f"run {run}: no endpoint reserved for its router")
        rules, connect = request.rules, request.connect
        if rules.get("enabled") is not True or rules.get("default_permission") != "deny":
            raise RequestError("rules: access rules that are enabled and deny by default")
        if not all(ENDPOINT_PATTERN.fullmatch(e) and e.startswith("tls/") for e in connect):
            raise RequestError("connect: a list of tls/HOST:PORT endpoints")
        try:
            on_host.router = LocalRouter.start(
                on_host.folder, rules, Tls.of(self.certs, host_identity(self.name)), endpoint,
                connect, name=self.name, token=keys.host(self.name))
        except SecureRunError as err:
            raise RequestError(f"run {run}: {err}") from None
        on_host.started = True
        print(f"host {self.name}: run {run}: router on {endpoint} (pid "
              f"{on_host.router.pid})", flush=True)
        return {"endpoint": endpoint, "pid": on_host.router.pid}

    def op_router_stop(self, request: RouterStop, _peer: Peer) -> dict[str, Any]:
        run, on_host = request.run, self._run(request.run)
        if on_host.router is None:
            raise RequestError(f"run {run}: no router of it here")
        return {"denials": on_host.router.stop()}

    def op_teardown(self, request: Teardown, _peer: Peer) -> dict[str, Any]:
        self._run(request.run)
        self.teardown(request.run)
        return {}

    # --- the daemon's own loop ----------------------------------------------------------------

    def teardown(self, run: str, why: str = "asked") -> None:
        on_host = self.runs.pop(run, None)
        if on_host is None:
            return
        processes = [p for ps in on_host.processes.values() for p in ps]
        for p in processes:
            if p.state() == "T":             # a frozen process cannot act on a SIGTERM
                p.send_signal(signal.SIGCONT)
        stop_all(processes, grace_s=1.0)
        on_host.robots.close()             # the launcher, after its robots
        if on_host.router is not None:     # last: the processes were its clients
            on_host.router.stop()
        shutil.rmtree(on_host.folder, ignore_errors=True)
        codes = ", ".join(f"{p.name} {describe_exit(p.poll())}" for p in processes
                          if p.poll() is not None) or "none"
        print(f"host {self.name}: run {run} torn down ({why}); {codes}", flush=True)
        self.torn_down.append(run)

    def expire(self, now: float | None = None) -> None:
        """Tear down every run reserved here that has not started in time: its ports are
        free again and its folder is gone (nothing ran in it)."""
        now = time.monotonic() if now is None else now
        timeout = self.limits.reservation_timeout_s
        with self.lock:
            for run in [r for r, on_host in self.runs.items()
                        if not on_host.started and now - on_host.reserved_at > timeout]:
                self.teardown(run, f"its reservation expired: not started within {timeout:g} s")
                self.expired[run] = None
                while len(self.expired) > 1000:
                    del self.expired[next(iter(self.expired))]

    def reap(self) -> None:
        with self.lock:
            for on_host in self.runs.values():
                for ps in on_host.processes.values():
                    ps[-1].poll()

    def orchestrator_gone(self, run: str) -> None:
        with self.lock:
            if run in self.runs:
                self.teardown(run, "its orchestrator disappeared")

    def teardown_all(self) -> None:
        with self.lock:
            for run in list(self.runs):
                self.teardown(run, "the host is stopping")


def daemon_config(daemon: HostDaemon, listen: list[str], connect: list[str]) -> Any:
    """A plain host: a peer, which takes no message longer than `ZENOH_MESSAGE_FACTOR` times
    its longest request (Zenoh drops one while it reassembles it, so that no more of it is
    ever held; a peer routes nothing, so its session gets nothing else that long), and has no
    shared-memory pool (Zenoh's 16 MiB one, which the first large requests from a peer on this
    machine filled: 20 MB more resident, measured; a daemon of small requests needs none).
    A secure host: a router, mTLS only, with the control-plane rules; the routers it trusts are
    the hosts its certificate folder has certificates for (a router may pass on the replies of
    other hosts, a fetched trajectory among them: Zenoh's own limits stay)."""
    import json

    import zenoh

    from orchestrator.security.certs import host_identity
    from protocol.session.access_rules import daemon_access_control
    from protocol.session.transport import router_config, session_config
    if daemon.certs is None:
        config = session_config(listen, connect)
        config.insert_json5("transport/shared_memory/enabled", "false")
        config.insert_json5("transport/link/rx/max_message_size", str(
            ZENOH_MESSAGE_FACTOR * daemon.limits.max_request_bytes))
        return config
    hosts = sorted(p.name[:-len(".pem")] for p in daemon.certs.glob("host-*.pem"))
    return zenoh.Config.from_json5(json.dumps(router_config(
        listen, connect, Tls.of(daemon.certs, host_identity(daemon.name)),
        daemon_access_control(hosts))))


def serve(daemon: HostDaemon, listen: list[str], connect: list[str]) -> int:
    from protocol.shell import interrupt_on_signals
    from protocol.session.transport import LivelinessChange, Transport

    interrupt_on_signals()
    try:
        with Transport(daemon_config(daemon, listen, connect), None,
                       exact_keys=daemon.certs is not None) as transport:
            transport.watch_links()
            daemon.linked = transport.linked
            transport.serve_limited(
                keys.host_rpc(daemon.name),
                lambda q: daemon.answer(q.key, q.payload, q.size, q.source),
                daemon.limits.largest_request(daemon.certs is not None))
            transport.watch_liveliness("fleet/*/alive/" + keys.ORCHESTRATOR)
            transport.declare_token(keys.host(daemon.name))
            where = (f"run routers on {daemon.address}, mutual TLS" if daemon.certs else
                     f"processes listen on {daemon.address}")
            limits = daemon.limits
            print(f"host {daemon.name}: serving on {', '.join(listen)} ({where}, ports "
                  f"{daemon.ports.start}-{daemon.ports.stop - 1}; requests up to "
                  f"{limits.max_request_bytes} bytes, reservations expire after "
                  f"{limits.reservation_timeout_s:g} s, at most {limits.max_reservations} "
                  f"a client)", flush=True)
            try:
                while True:
                    item = transport.poll(0.2)
                    if isinstance(item, LivelinessChange) and not item.alive:
                        daemon.orchestrator_gone(item.key.split("/")[1])
                    daemon.reap()
                    daemon.expire()
                    daemon.refusals.flush()
            finally:
                daemon.refusals.flush()
                daemon.teardown_all()
    except KeyboardInterrupt:
        print(f"host {daemon.name}: stopped", flush=True)
        return 0


def build_parser(prog: str = "fleet host") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog, description="A daemon that starts, signals and reports fleet processes on "
        "this machine for `fleet run --hosts`. Requests come over Zenoh; nothing it runs is "
        "taken from them but typed fields.")
    parser.add_argument("--name", required=True, help="this host's name ([a-z0-9_-], unique)")
    parser.add_argument("--listen", action="append", required=True, metavar="ENDPOINT",
                        help="where orchestrators reach this daemon, e.g. tcp/10.0.0.2:7447")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                        help="an endpoint to connect to as well (repeatable)")
    parser.add_argument("--address", default=None,
                        help="the address fleet processes listen on (default: the address of "
                             "the first --listen)")
    parser.add_argument("--ports", default="17000-17999", metavar="LOW-HIGH",
                        help="the ports fleet processes may listen on (default 17000-17999)")
    parser.add_argument("--certs", type=Path, default=None, metavar="DIR",
                        help="a secure host: the certificate folder made by `fleet certs` "
                             "(this host's, the CA's and its processes' files; not the CA "
                             "key); every --listen and --connect is then tls/")
    parser.add_argument("--workdir", type=Path, default=None,
                        help="where runs keep their files on this host (default: a fresh "
                             "temporary folder)")
    default = HostLimits()
    parser.add_argument("--max-request-bytes", type=int, default=default.max_request_bytes,
                        metavar="N", help="refuse a longer request by its length, before it "
                        f"is decoded (default {default.max_request_bytes}; a 10,000-robot "
                        "reserve is 70 KB)")
    parser.add_argument("--max-rules-bytes", type=int, default=default.max_rules_bytes,
                        metavar="N", help="a secure host: the same for a run's access rules, "
                        "about 2.3 KB a robot (default "
                        f"{default.max_rules_bytes}, some 14,000 robots)")
    parser.add_argument("--reservation-timeout", type=float,
                        default=default.reservation_timeout_s, metavar="S",
                        help="tear down a run that reserved endpoints here and started "
                             "nothing within S seconds: its ports free again, its folder "
                             f"removed (default {default.reservation_timeout_s:g})")
    parser.add_argument("--max-reservations", type=int, default=default.max_reservations,
                        metavar="N", help="refuse a client (a Zenoh session, by its zid) "
                        "a reservation for one more run while N of its runs are reserved "
                        f"here and not started (default {default.max_reservations})")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not HOST_NAME_PATTERN.fullmatch(args.name):
        print(f"fleet host: error: --name {args.name!r}: use [a-z0-9_-]{{1,64}}", file=sys.stderr)
        return 2
    try:
        ports = parse_ports(args.ports)
    except ValueError as err:
        print(f"fleet host: error: {err}", file=sys.stderr)
        return 2
    if args.certs is not None:
        plain = [e for e in args.listen + args.connect if not e.startswith("tls/")]
        if plain:
            print(f"fleet host: error: {plain[0]}: a secure host listens and connects over "
                  f"tls/ only", file=sys.stderr)
            return 2
        from orchestrator.security.certs import host_identity
        try:
            Tls.of(args.certs, host_identity(args.name)).check()
        except TlsFilesError as err:
            own = args.certs / args.name           # given `certs/hosts/`, not its folder
            hint = f" (this host's own folder is {own}?)" if (own / f"{CA_NAME}.pem").is_file() \
                else ""
            print(f"fleet host: error: certificate of host {args.name}: {err}{hint}",
                  file=sys.stderr)
            return 2
    limits = HostLimits(args.max_request_bytes, args.max_rules_bytes,
                        args.reservation_timeout, args.max_reservations)
    try:
        limits.check()
    except ValueError as err:
        print(f"fleet host: error: {err}", file=sys.stderr)
        return 2
    address = args.address or args.listen[0].split("/", 1)[-1].rsplit(":", 1)[0]
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix=f"fleet-host-{args.name}-"))
    workdir.mkdir(parents=True, exist_ok=True)
    return serve(HostDaemon(args.name, address, ports, workdir, args.certs, limits),
                 args.listen, args.connect)


if __name__ == "__main__":
    sys.exit(main())
