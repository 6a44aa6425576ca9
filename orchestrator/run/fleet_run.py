"""`fleet run`: the scenario as a fleet of processes over Zenoh.

The orchestrator writes the resolved scenario into the run folder, picks an endpoint for every
process, spawns the world and one agent per robot, waits until all of them are connected to
everyone they talk to (their `ready` liveliness tokens), starts the run, shows progress, stops
it and collects `trajectory.npz` (written by the world, in the `fleet sim` format),
`metrics.json`, per-process logs (`logs/`), message statistics (`stats.json`), the pids of
the processes it started (`pids.json`), how the run ended (`status.json`) and its history
(`history.jsonl`, orchestrator/run/history.py: appended as things happen, the nemesis' operations
among them; the world asks the nemesis with `NemesisOp`, orchestrator/run/nemesis.py carries them
out).

Results are never lost or corrupt (orchestrator/outputs/results.py): every file is written whole or not
at all; a run into a folder that holds a previous run works beside it and replaces it only when
complete. An interrupted (SIGINT, SIGTERM) or failed run still stops every process, saves the
trajectory of the steps done (the world writes it on any end), the statistics the processes
sent, metrics of those steps and its status, and says where.

Links: peers do not route for each other with gossip off, so every pair that exchanges messages
connects directly: the world and every agent to the orchestrator, every agent to the world, and
each edge of the communication graph once.

Secure runs (`certs`): every process, the orchestrator too, is instead a client of a router over
mutual TLS with its own certificate, and listens nowhere; the router applies access rules made
from the scenario (`protocol.session.access_rules`, written to `access_rules.json5`), and what they
denied goes into `stats.json` (`routers`). On this machine the orchestrator starts that router
and stops it last (`orchestrator.security.secure_run`).
"""

from __future__ import annotations

import json
import os
import re
import secrets
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from orchestrator.run.processes import Host, LocalHost, ProcessHandle, describe_exit, stop_all
from orchestrator.run.process_spec import ProcessSpec
from orchestrator.hosts.daemon import ROUTER
from orchestrator.hosts.client import HostError
from orchestrator.run.hold import RELEASE, HoldSwitch
from orchestrator.run.history import HISTORY_FILE, HistoryLog, end_lines, fault_lines
from engine.metrics import compute_metrics
from orchestrator.run.nemesis import Fleet, Nemesis
from protocol.atomic_files import remove_leftover_writes, write_bytes
from protocol.journal import JOURNAL_FILE, recover_trajectory
from protocol.shell import busy_fraction, machine_cpu_times, usable_cores
from orchestrator.outputs.results import (OutputError, RunFolder, estimated_trajectory_bytes,
                                  output_error, read_trajectory, write_json, write_scenario,
                                  write_status)
from protocol.wire import keys
from protocol.wire.messages import Control, NemesisOp, Progress, Stats, new_run_key
from protocol.session.params import answer_params
from protocol.scenario.spec import Scenario
from protocol.session.tls_files import Tls
from protocol.session.transport import (DEFAULT_LEASE_MS, LivelinessChange, Sample, Transport,
                                        secure_client_config, secure_peer_config,
                                        session_config)
from orchestrator.security.certs import LOCAL_HOST, host_identity
from orchestrator.security.secure_run import (ROUTER_START_S, LocalRouter, SecureRunError,
                                     check_identities, local_identities, write_access_rules)


HOST_WAIT_S = 5.0
"""How long a host named in the placement may take to answer before the run is refused."""


def place(s: Scenario, hosts: list[str], explicit: dict[str, str],
          ids: list[str]) -> dict[str, str]:
    """Process -> host: what the scenario's `placement` says, else robots round robin over the
    hosts (in robot order) and the world and the dashboard on the first."""
    unknown = sorted(set(explicit.values()) - set(hosts))
    if unknown:
        raise FleetError(f"placement names host(s) {', '.join(unknown)}, not among --hosts "
                         f"{','.join(hosts)}")
    placement = {keys.WORLD: hosts[0], keys.DASHBOARD: hosts[0]}
    for i, rid in enumerate(ids):
        placement[rid] = hosts[i % len(hosts)]
    placement.update(explicit)
    return placement


class FleetError(Exception):
    """The fleet run failed; the message says which process and why."""

    saved: str = ""
    """What of the run was saved, and where (set once the results are written)."""


class FleetInterrupted(KeyboardInterrupt):
    """The run was interrupted (SIGINT, SIGTERM); every process was stopped and `saved` says
    what of the run was saved, and where."""

    def __init__(self, signal_name: str, saved: str) -> None:
        super().__init__(signal_name)
        self.saved = saved


@dataclass(frozen=True)
class DashboardOptions:
    """A live Rerun dashboard process for the run."""

    web: bool = False
    """Serve the web viewer (and keep serving after the run until stopped)."""
    native: bool = False
    """Spawn the native viewer where there is a display."""
    web_port: int = 9090
    grpc_port: int = 9876
    bind: str = "127.0.0.1"

    @property
    def url(self) -> str:
        from orchestrator.outputs.viewer import grpc_url, viewer_url
        return viewer_url(self.web_port, grpc_url(self.grpc_port, self.bind), self.bind)


@dataclass
class FleetResult:
    out: Path
    metrics: dict[str, Any]
    stats: dict[str, Any]
    startup_s: float
    run_s: float
    dashboard: ProcessHandle | None = None
    """Still serving the web viewer when the run used `DashboardOptions(web=True)`."""


@dataclass
class _Run:
    """How far a run got: its timings, the statistics collected at its stop and what ended it
    otherwise."""

    startup_s: float = 0.0
    run_s: float = 0.0
    stats: dict[str, Any] | None = None
    failure: BaseException | None = None


def run_id_for(name: str) -> str:
    slug = re.sub(r"[^a-z0-9_-]+", "-", name.lower()).strip("-")[:40] or "run"
    return f"{slug}-{secrets.token_hex(3)}"


PLAIN_INTERVAL_S = 10.0
"""Off a terminal, between the quarters, a plain progress line once this long has passed since
the last one."""
PLAIN_MIN_GAP_S = 2.0
"""Off a terminal, never two plain progress lines closer than this (but the last one)."""


def _terminal_columns(stream: TextIO) -> int:
    """The width of the terminal `stream` writes to; 0 for anything else (including a terminal
    of no size, where a bar would show nothing)."""
    try:
        return os.get_terminal_size(stream.fileno()).columns if stream.isatty() else 0
    except (OSError, ValueError, AttributeError):
        return 0


class ProgressLine:
    """Progress of `steps` steps (or runs: `unit`) with rate and ETA, by tqdm. On a terminal, a
    bar redrawn in place; elsewhere (a log, a pipe, CI) plain lines without carriage returns, one
    at the first step and at each quarter done, one `interval_s` after the last in between,
    never two within `min_gap_s`, and the last state at the `end`. `note(text)` prints a line
    above the bar. A second one opened while one is shown (a run's steps inside a sweep) goes
    below it and is cleared when it ends."""

    def __init__(self, steps: int, enabled: bool, *, unit: str = "step", done: int = 0,
                 stream: TextIO | None = None, interval_s: float = PLAIN_INTERVAL_S,
                 min_gap_s: float = PLAIN_MIN_GAP_S) -> None:
        self.steps = max(steps, 1)
        self.enabled = enabled
        self.unit = unit
        self.interval_s = interval_s
        self.min_gap_s = min_gap_s
        self.stream = stream or sys.stderr
        self.tty = _terminal_columns(self.stream) > 0
        self.n = self.initial = done
        self.started = time.monotonic()
        self.printed_n = done
        self.printed_at = -float("inf")
        self.bar: Any = None
        if enabled and self.tty:
            from tqdm import tqdm
            self.bar = tqdm(total=self.steps, initial=done, unit=unit, file=self.stream,
                            bar_format="  {percentage:3.0f}%|{bar}| " + self._counts(),
                            mininterval=0.5, dynamic_ncols=True, leave=None)

    def _counts(self) -> str:
        return f"{{n_fmt}}/{{total_fmt}} {self.unit}s [{{elapsed}}<{{remaining}}, {{rate_fmt}}]"

    def show(self, step: int) -> None:
        if not self.enabled or step == self.n:
            return
        if self.bar is not None:
            self.bar.update(step - self.n)
            self.n = step
            return
        self.n = step
        now = time.monotonic()
        quarter = step * 4 // self.steps > self.printed_n * 4 // self.steps
        if (quarter or now - self.printed_at >= self.interval_s) and \
                now - self.printed_at >= self.min_gap_s:
            self._plain(now)

    def _plain(self, now: float) -> None:
        from tqdm import tqdm
        line = tqdm.format_meter(self.n, self.steps, now - self.started, unit=self.unit,
                                 initial=self.initial, bar_format="  " + self._counts())
        print(line, file=self.stream, flush=True)
        self.printed_n, self.printed_at = self.n, now

    def note(self, text: str, always: bool = False) -> None:
        """A line of its own, above the bar on a terminal (`always`: even when not shown)."""
        if not self.enabled:
            if always:
                print(text, file=self.stream, flush=True)
            return
        if self.bar is not None:
            self.bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def end(self) -> None:
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        elif self.n != self.printed_n:
            self._plain(time.monotonic())


EXIT_GRACE_S = 5.0
"""After the stop, how long the processes get to exit by themselves (they normally take well
under a second; a loaded machine can take longer) before SIGTERM."""
SALVAGE_GRACE_S = 1.5
"""After an interrupt or a failure, how long the processes get to act on the stop (the world
saves its trajectory, everyone sends statistics) and exit before SIGTERM (on which the world
still saves its trajectory) and, 0.5 s later, SIGKILL."""


class FleetRun:
    """One run of the fleet; `execute` returns only when every process it started is gone."""

    def __init__(self, s: Scenario, out: Path, *, realtime: bool, host: Host,
                 zenoh_config: Path | None, start_timeout: float | None,
                 show_progress: bool, dashboard: DashboardOptions | None = None,
                 after_start: Callable[[Transport, str], None] | None = None,
                 before_start: Callable[[Transport, str], None] | None = None,
                 extra_outputs: Callable[[Path, FleetResult], None] | None = None,
                 hosts: dict[str, Host] | None = None, listen: str | None = None,
                 connect: tuple[str, ...] | list[str] = (), certs: Path | None = None,
                 hold: HoldSwitch | None = None, pace: float = 0.0) -> None:
        self.s = s
        self.pace = pace
        """Lockstep: the world steps at most this many times real time (0: as fast as it
        can), so that a dashboard can be watched."""
        self.hold = hold
        """Lockstep: where the run is first held, and the SIGUSR1s that hold and release it."""
        self.held_at: int | None = None               # the world said it holds before it
        self.holding = False
        """A hold was sent or reported by the world and not released since (a SIGUSR1 then
        releases the run)."""
        self.progress_seq = 0                         # the world's last progress report taken
        self.certs = Path(certs) if certs is not None else None
        """A secure run: the certificate folder (`fleet certs`)."""
        self.machine_busy: float | None = None
        """The share of this machine's cores busy while the run ran, whoever used them (None
        where it cannot be read, or the run may not use every core)."""
        self.router_endpoint: dict[str, str] = {}     # host -> its router's endpoint
        self.out = Path(out)       # the folder asked for; once open, the one the run writes in
        self.folder: RunFolder | None = None
        self.extra_outputs = extra_outputs
        self.pids: dict[str, int] = {}
        self.realtime = realtime
        self.host = host
        self.zenoh_config = zenoh_config
        self.start_timeout = start_timeout or 30.0 + 0.2 * len(s.robots)
        self.show_progress = show_progress
        self.run = run_id_for(s.name)
        self.ids = list(s.robot_ids)
        self.dashboard = dashboard
        self.processes: dict[str, ProcessHandle] = {}
        self.stats_samples: list[Sample] = []
        self.gone: set[str] = set()                   # robots the run goes on without
        self.specs: dict[str, ProcessSpec] = {}
        self.hosts: dict[str, Host] = {host.name: host}
        self.placement: dict[str, str] = {n: host.name for n in (keys.WORLD, keys.DASHBOARD,
                                                                  *self.ids)}
        self.clock_offsets: dict[str, float] = {}     # host -> its clock minus ours [s]
        self.host_info: dict[str, dict[str, Any]] = {}
        self.hosts_lost: list[dict[str, Any]] = []
        self.listen = listen
        self.connect = tuple(connect)
        if hosts:
            self.hosts = dict(hosts)
            self.placement = place(s, list(hosts), dict(s.placement), self.ids)
        self.alive: set[str] = set()                  # processes whose `alive` token is up
        self.history = HistoryLog(self.out / HISTORY_FILE)   # opened in the run folder
        self.started = False                          # the start was sent
        self.after_start = after_start
        self.before_start = before_start
        self.key = new_run_key()
        """The run's key: made here, handed to each child through its standard input."""
        self.nemesis = Nemesis(s, Fleet(self.processes, self.gone, self._host_of, self.specs,
                                        self.out / "logs", self.key, self._record_pid),
                               self.history.append)

    # --- launching ------------------------------------------------------------------------------

    def _specs(self, endpoint: dict[str, str], scenario_path: Path) -> dict[str, ProcessSpec]:
        """What to start for every process, placed on its host. A process on this machine
        reads the scenario file; one on a remote host asks the orchestrator for its part over
        Zenoh, and a remote world keeps its results in the host's own folder."""
        def spec(name: str, role: str, connect: list[str], **extra: Any) -> ProcessSpec:
            local = self._is_local(name)
            if self.certs is not None:        # a client of its host's router, nothing else
                connect = [self.router_endpoint[self.placement[name]]]
                extra.pop("rejoin_connect", None)
                if local:
                    tls = Tls.of(self.certs, name)
                    extra.update(tls_ca=str(tls.ca), tls_cert=str(tls.cert),
                                 tls_key=str(tls.key))
                extra["secure"] = True
            return ProcessSpec(
                self.run, name, role, tuple(connect), listen=endpoint.get(name, ""),
                realtime=self.realtime, start_timeout=self.start_timeout + 5.0,
                clock_offset_s=self.clock_offsets.get(self.placement[name], 0.0),
                scenario=str(scenario_path) if local else None,
                zenoh_config=str(self.zenoh_config) if local and self.zenoh_config else None,
                **extra)

        orchestrator = endpoint.get(keys.ORCHESTRATOR, "")
        specs = {keys.WORLD: spec(keys.WORLD, "world", [orchestrator],
                                  out=str(self.out) if self._is_local(keys.WORLD) else None,
                                  frames=self.dashboard is not None, pace=self.pace)}
        if self.dashboard is not None:
            d = self.dashboard
            specs[keys.DASHBOARD] = spec(
                keys.DASHBOARD, "dashboard", [orchestrator, endpoint.get(keys.WORLD, "")], web=d.web,
                native=d.native, web_port=d.web_port, grpc_port=d.grpc_port, bind=d.bind,
                out=str(self.out / "logs") if self._is_local(keys.DASHBOARD) else None)
        for i, rid in enumerate(self.ids):
            connect = [orchestrator, endpoint.get(keys.WORLD, "")]
            rejoin = []
            for nid, _ in self.s.neighbours(rid):
                # one connection per graph edge; a robot that rejoins (restart, thaw) dials the
                # other neighbours too rather than wait for them to dial it again (their retry
                # may hang on the connection a frozen process accepted but never answered)
                (connect if self.s.index_of(nid) < i else rejoin).append(endpoint.get(nid, ""))
            specs[rid] = spec(rid, "agent", connect, rejoin_connect=tuple(rejoin))
        return specs

    @property
    def remote_hosts(self) -> dict[str, Any]:
        return {n: h for n, h in self.hosts.items() if getattr(h, "remote", False)}

    def _prepare_hosts(self, transport: Transport) -> None:
        """Every host in the placement must be up (checked before anything starts); measure
        each one's clock against ours."""
        for name, host in self.remote_hosts.items():
            host.attach(transport)
            deadline = time.monotonic() + HOST_WAIT_S
            while True:
                try:
                    hello = host.hello(timeout=1.0)
                    break
                except HostError as err:
                    if time.monotonic() > deadline:
                        placed = sorted(n for n, h in self.placement.items() if h == name)
                        raise FleetError(f"host {name} is not up (placed on it: "
                                         f"{', '.join(placed)}): {err}; start `fleet host "
                                         f"--name {name} ...` there and pass its endpoint with "
                                         f"--connect") from None
            offset = host.clock_offset()
            self.clock_offsets[name] = offset.offset_s
            self.host_info[name] = {"address": hello.get("address"), "pid": hello.get("pid"),
                                    "secure": bool(hello.get("secure")),
                                    "clock_offset_s": offset.offset_s,
                                    "clock_offset_uncertainty_s": offset.rtt_s / 2,
                                    "rtt_s": offset.rtt_s, "samples": offset.samples}

    def _collect_from_hosts(self) -> dict[str, Any]:
        """What processes on remote hosts left there: the world's results and every log, into
        the run folder on this machine, as a single-host run leaves them."""
        for name, host in self.remote_hosts.items():
            placed = [n for n, h in self.placement.items() if h == name and n in self.specs]
            info = self.host_info.setdefault(name, {})
            info["processes"] = placed
            if host.lost:
                info["lost"] = True
                continue
            try:
                for process in placed:
                    for what, path in (("log", f"logs/{process}.log"),
                                       ("restart_log", f"logs/{process}.restart.log")):
                        data = host.fetch(self.run, process, what)
                        if data is not None:
                            write_bytes(self.out / path, data)
                    if process == keys.WORLD:
                        for what, path in (("trajectory", "trajectory.npz"),
                                           ("world_stats", "stats/world.json"),
                                           ("journal", JOURNAL_FILE)):
                            if what == "journal" and (self.out / "trajectory.npz").exists():
                                continue            # only a world that died leaves one
                            data = host.fetch(self.run, process, what)
                            if data is not None:
                                write_bytes(self.out / path, data)
            except HostError as err:
                info["fetch_error"] = str(err)
        return self.host_info

    def _teardown_hosts(self) -> None:
        for host in self.hosts.values():
            close = getattr(host, "close", None)     # this machine's robot launcher
            if close is not None:
                close()
        for host in self.remote_hosts.values():
            if not host.lost:
                try:
                    host.teardown(self.run)
                except HostError:
                    pass

    def _is_local(self, name: str) -> bool:
        return not getattr(self.hosts[self.placement[name]], "remote", False)

    def _host_of(self, name: str) -> Host:
        return self.hosts[self.placement[name]]

    def execute(self) -> FleetResult:
        """Run, stop every process, write the results and put them in place. Raises OutputError
        (before_run) for an output folder that cannot be used, FleetError when the run failed
        and FleetInterrupted on SIGINT/SIGTERM, each after saving what it could."""
        if self.certs is not None:      # before anything starts, even the run folder
            try:            # on other hosts, each host checks the files of what it starts
                self.tls = check_identities(self.certs, [keys.ORCHESTRATOR] if
                                            self.remote_hosts else local_identities(
                                                self.s, self.dashboard is not None))
            except SecureRunError as err:
                raise FleetError(str(err)) from None
            if self.remote_hosts and self.listen is not None:
                raise FleetError("a secure run listens nowhere on this machine: drop --listen "
                                 "(the hosts' routers carry the run)")
            plain = [e for e in self.connect if not e.startswith("tls/")]
            if self.remote_hosts and (plain or not self.connect):
                raise FleetError(f"a secure run on other hosts reaches their daemons over tls/ "
                                 f"endpoints: --connect {plain[0] if plain else '(none given)'}")
        self.folder = RunFolder.open(self.out, estimated_trajectory_bytes(self.s))
        self.out = self.folder.work
        # the history is written live, into the folder the run works in (the staging folder
        # when a previous run is there): what the nemesis does is on disk as it happens
        self.history.path = self.out / HISTORY_FILE
        self.nemesis.fleet.logs = self.out / "logs"
        try:
            scenario_path = write_scenario(self.out, self.s)   # what every process reads
        except OSError as err:
            raise output_error(err, self.out, before_run=True) from err
        launched = time.monotonic()
        if self.certs is not None:
            return self._execute_secure(scenario_path, launched)
        if self.remote_hosts:
            if self.listen is None:
                raise FleetError("a run on other hosts needs --listen: an endpoint of this "
                                 "machine that the hosts can reach, e.g. tcp/10.0.0.1:7500")
            own = self.listen
        else:
            own = LocalHost().reserve(self.run, [keys.ORCHESTRATOR])[keys.ORCHESTRATOR]
        self._own_endpoint = own
        config = session_config([own], list(self.connect), user_config=self.zenoh_config)
        return self._execute_with(Transport(config, self.key), scenario_path, launched)

    def _execute_secure(self, scenario_path: Path, launched: float) -> FleetResult:
        """Certificates first (a missing or unreadable one names the file before anything
        starts), the rules into the run folder, the router, then the run as its clients."""
        if self.remote_hosts:
            return self._execute_secure_on_hosts(scenario_path, launched)
        tls = self.tls
        rules = write_access_rules(self.out, self.s, self.run, [LOCAL_HOST])
        port = LocalHost().reserve(self.run, ["router"])["router"].rsplit(":", 1)[1]
        try:
            router = LocalRouter.start(self.out, rules, tls[host_identity(LOCAL_HOST)],
                                       f"tls/127.0.0.1:{port}")
        except SecureRunError as err:
            raise FleetError(str(err)) from None
        self._record_pid("router", router.pid)
        self.router_endpoint = {name: router.endpoint for name in self.hosts}
        self.router = router
        try:
            config = secure_client_config([router.endpoint], tls[keys.ORCHESTRATOR])
            return self._execute_with(Transport(config, self.key, exact_keys=True),
                                      scenario_path, launched)
        finally:
            router.stop()          # already stopped after a normal end; never left behind

    def _execute_secure_on_hosts(self, scenario_path: Path, launched: float) -> FleetResult:
        """Across hosts: the orchestrator reaches the daemons' own routers over mutual TLS (a
        peer that listens nowhere); each host starts a router of this run with the rules,
        dialling the routers of the hosts before it; the run's processes are clients of their
        host's router and the orchestrator of the first host's."""
        tls = self.tls[keys.ORCHESTRATOR]
        names = list(self.remote_hosts)
        rules = write_access_rules(self.out, self.s, self.run, names)
        with Transport(secure_peer_config(list(self.connect), tls), None,
                       exact_keys=True) as daemons:
            # the daemons tear this run down when this token goes (the orchestrator died)
            daemons.declare_token(keys.alive(self.run, keys.ORCHESTRATOR))
            self._prepare_hosts(daemons)
            plain = [n for n, info in self.host_info.items() if not info.get("secure")]
            if plain:
                raise FleetError(f"host {plain[0]} is not secure: start its daemon with "
                                 f"--certs DIR (or run with --insecure)")
            try:
                for name in names:      # every identity's files, before anything starts
                    placed = [p for p, h in self.placement.items() if h == name and (
                        p != keys.DASHBOARD or self.dashboard is not None)]
                    self.hosts[name].call("check_identities", names=placed)
                for name in names:
                    host = self.hosts[name]
                    endpoint = host.reserve(self.run, [ROUTER])[ROUTER]
                    host.call("router", timeout=ROUTER_START_S + 5.0, run=self.run,
                              rules=rules, connect=list(self.router_endpoint.values()))
                    self.router_endpoint[name] = endpoint
                config = secure_client_config([self.router_endpoint[names[0]]], tls)
                return self._execute_with(Transport(config, self.key, exact_keys=True),
                                          scenario_path, launched)
            except HostError as err:
                raise FleetError(str(err)) from None
            finally:
                self._teardown_hosts()   # routers too; already done after a normal end

    def _stop_host_routers(self) -> dict[str, Any]:
        """What each host's router of this run denied, as it stops (after every process)."""
        denied: dict[str, Any] = {}
        for name, host in self.remote_hosts.items():
            if name not in self.router_endpoint or host.lost:
                continue
            try:
                denied[name] = host.call("router_stop", timeout=10.0,
                                         run=self.run)["denials"] or {"error": "no count"}
            except HostError as err:
                denied[name] = {"error": str(err)}
        return denied

    def _execute_with(self, transport: Transport, scenario_path: Path,
                      launched: float) -> FleetResult:
        lingering: ProcessHandle | None = None
        self.history.extend(fault_lines(self.s))     # the plan first; then what happens
        with transport:
            if transport.exact_keys:
                for name in self.remote_hosts:
                    transport.watch_liveliness(keys.host(name))
            else:
                transport.watch_liveliness(keys.all_hosts())
            if not self.host_info:       # a secure run met its hosts on another session
                self._prepare_hosts(transport)
            endpoint = {}
            if self.certs is None:
                endpoint[keys.ORCHESTRATOR] = self._own_endpoint
                for host_name, host in self.hosts.items():
                    placed = [n for n in (keys.WORLD, keys.DASHBOARD, *self.ids)
                              if self.placement[n] == host_name]
                    if placed:
                        endpoint.update(host.reserve(self.run, placed))
            control = transport.publisher(keys.control(self.run))
            transport.subscribe(keys.progress(self.run), "progress")
            transport.subscribe(keys.nemesis(self.run), "nemesis")
            everyone = [keys.WORLD, *self.ids, keys.DASHBOARD]
            answer = answer_params(self.s, self.run, self.key)
            if transport.exact_keys:       # the routers allow exact keys only
                for name in everyone:
                    transport.subscribe(keys.stats(self.run, name), "stats")
                    transport.watch_liveliness(keys.ready(self.run, name))
                    transport.watch_liveliness(keys.alive(self.run, name))
                    transport.serve(keys.params(self.run, name), answer)
            else:
                transport.subscribe(keys.all_stats(self.run), "stats")
                transport.watch_liveliness(keys.all_ready(self.run))
                transport.watch_liveliness(keys.all_alive(self.run))
                transport.serve(keys.all_params(self.run), answer)
            transport.declare_token(keys.alive(self.run, keys.ORCHESTRATOR))
            try:
                run = self._run(transport, control, endpoint, scenario_path, launched)
                lingering = self.processes.get(keys.DASHBOARD) if (
                    run.failure is None and self.dashboard is not None and self.dashboard.web) \
                    else None
                stats, failure = self._stop(transport, control, run.failure, lingering,
                                            run.stats)
                stats["hosts"] = self._collect_from_hosts()
                if self.certs is not None and self.remote_hosts:
                    stats["routers"] = self._stop_host_routers()
            except KeyboardInterrupt:     # a second one, before the stop got going
                self._kill_all()
                raise
            finally:
                self._teardown_hosts()
        router = getattr(self, "router", None)
        if router is not None:         # last: every process has stopped
            stats["routers"] = {LOCAL_HOST: router.stop() or {"error": "no count"}}
        try:
            result = self._finish(stats, run.startup_s, run.run_s, failure)
        except BaseException:
            if lingering is not None:
                stop_all([lingering], grace_s=0.0)
            raise
        result.dashboard = lingering
        return result

    def _run(self, transport: Transport, control: Any, endpoint: dict[str, str],
             scenario_path: Path, launched: float) -> _Run:
        """Spawn, wait until ready, start, watch until the world is done, stop and collect the
        statistics; what went wrong (an interrupt too) is returned, not raised."""
        run = _Run()
        run_started: float | None = None
        try:
            self.specs.update(self._specs(endpoint, scenario_path))
            self._record_pid("orchestrator", os.getpid())
            for name, spec in self.specs.items():
                host = self._host_of(name)
                self.processes[name] = host.spawn(spec, self.out / "logs" / f"{name}.log",
                                                  self.key)
                launcher = getattr(host, "launcher", None)
                if launcher is not None and "launcher" not in self.pids:
                    self._record_pid("launcher", launcher.pid)    # it forks the robots
            # the pids once every spawn is asked for: a forked robot's comes with the
            # launcher's answer, which the next spawn need not wait for
            self._record_pids({name: self.processes[name].pid for name in self.specs})
            self._wait_ready(transport)
            run.startup_s = time.monotonic() - launched
            if self.before_start is not None:
                self.before_start(transport, self.run)
            if self.hold is not None and self.hold.before_start:
                self._wait_released(transport)
            if self.hold is not None and self.hold.at is not None:
                control.put(Control(keys.ORCHESTRATOR, control.next_seq(), time.time(), "hold",
                                    self.hold.at))
            control.put(Control(keys.ORCHESTRATOR, control.next_seq(), time.time(), "start", -1))
            self.started = True
            run_started = time.monotonic()
            # the whole machine's share only where the run may use all of it (its affinity):
            # else other cores' work would count against it
            cpu_before = machine_cpu_times() if usable_cores() == os.cpu_count() else None
            if self.after_start is not None:
                self.after_start(transport, self.run)
            final = self._watch(transport, control)
            run.run_s = time.monotonic() - run_started
            self.machine_busy = busy_fraction(cpu_before, machine_cpu_times())
            control.put(Control(keys.ORCHESTRATOR, control.next_seq(), time.time(), "stop", -1))
            run.stats = self._collect_stats(transport)
            if final.status != "done":
                raise FleetError(f"the world stopped the run: {final.detail}"
                                 + self._dead_processes_note())
        except BaseException as err:       # an interrupt too: stop, save, then say so
            run.failure = self._with_hosts_lost(transport, err)
            if run_started is not None and not run.run_s:
                run.run_s = time.monotonic() - run_started
        return run

    def _record_pid(self, name: str, pid: int) -> None:
        """`pids.json`: every process the run started (a restarted robot as `<id>.restart`)."""
        self._record_pids({name: pid})

    def _record_pids(self, pids: dict[str, int]) -> None:
        """Several at once: one write of the file (each is synced to disk)."""
        self.pids.update(pids)
        write_json(self.out / "pids.json", self.pids)

    def _stop(self, transport: Transport, control: Any, failure: BaseException | None,
              lingering: ProcessHandle | None, stats: dict[str, Any] | None
              ) -> tuple[dict[str, Any], BaseException | None]:
        """Stop every process it started; return the statistics they sent and what ended the
        run. After a failure or an interrupt the processes get the stop and SALVAGE_GRACE_S to
        act on it, then SIGTERM and SIGKILL. An interrupt here kills every process at once; if
        it is the second, it is raised."""
        try:
            if isinstance(failure, KeyboardInterrupt):
                print("fleet run: interrupted; stopping every process and saving the steps "
                      "done (interrupt again to kill them at once)", file=sys.stderr, flush=True)
            self.nemesis.heal()
            try:
                control.put(Control(keys.ORCHESTRATOR, control.next_seq(), time.time(), "stop", -1))
            except Exception:  # the session may be unusable on an interrupt; stop_all acts
                pass
            others = [p for p in self.processes.values() if p is not lingering] + \
                self.nemesis.retired
            if stats is not None:          # the run got to its stop: a normal exit
                stop_all(others, grace_s=EXIT_GRACE_S)
                return stats, failure
            stop_all(others, grace_s=SALVAGE_GRACE_S)
            return self._collect_stats(transport, timeout=0.2), failure
        except KeyboardInterrupt as err:
            self._kill_all()
            if isinstance(failure, KeyboardInterrupt):
                raise
            return stats or {"run": self.run, "processes": {}, "missing": [], "links": []}, err

    def _kill_all(self) -> None:
        """SIGKILL to every process it started, whatever further signals arrive meanwhile."""
        everyone = list(self.processes.values()) + self.nemesis.retired
        while True:
            try:
                for p in everyone:
                    p.send_signal(signal.SIGCONT)      # a frozen process cannot even die
                    p.send_signal(signal.SIGKILL)
                for p in everyone:
                    p.wait(1.0)
                # what a killed process was writing stays under its temporary name
                remove_leftover_writes(self.out)
                return
            except KeyboardInterrupt:
                continue

    def _finish(self, stats: dict[str, Any], startup_s: float, run_s: float,
                failure: BaseException | None = None) -> FleetResult:
        """Write stats.json, metrics.json (of the steps done) and status.json, let the caller
        add its outputs to a completed run, put the results in place; raise what ended an
        unfinished run, saying what was saved where."""
        assert self.folder is not None
        # every process has stopped; one killed mid-write (after the stop's grace) left a
        # temporary file
        remove_leftover_writes(self.out)
        stats["orchestrator"] = {"startup_s": startup_s, "run_s": run_s,
                                 "machine_busy": self.machine_busy,
                                 "exit_codes": {n: p.poll() for n, p in self.processes.items()},
                                 "nemesis": self.nemesis.log,
                                 "nemesis_refused": self.nemesis.refused,
                                 "hosts_lost": self.hosts_lost,
                                 "killed": sorted(set(self.nemesis.killed))}
        status = "completed" if failure is None else (
            "interrupted" if isinstance(failure, KeyboardInterrupt) else "failed")
        reason = "" if failure is None else _describe(failure)
        problems: list[OutputError] = []
        arrays: dict[str, np.ndarray] | None = None
        try:
            # a world that died left its journal
            recovered = recover_trajectory(self.out, list(self.s.robot_ids), self.s.dt)
        except OSError as err:
            recovered = None
            problems.append(output_error(err, self.out / "trajectory.npz"))
        if recovered is not None:
            reason += ("; " if reason else "") + (
                f"the world ended without saving its trajectory: {recovered} steps recovered "
                f"from its journal")
        try:
            arrays = read_trajectory(self.out)
        except FileNotFoundError:
            reason += ("; " if reason else "") + "the world saved no trajectory"
        except Exception as err:    # never with an atomic write; say so if it happens
            reason += ("; " if reason else "") + f"trajectory.npz unreadable: {err}"
        steps_done = 0 if arrays is None else int(arrays["t"].shape[0])
        metrics: dict[str, Any] = {}
        if arrays is not None:
            world_wall = stats["processes"].get(keys.WORLD, {}).get("wall_s") or run_s
            metrics = compute_metrics(self.s, arrays, world_wall)
            metrics["engine"] = "fleet-realtime" if self.realtime else "fleet-lockstep"
            metrics["startup_s"] = startup_s
            if self.realtime:       # cores: only when every process ran on this machine
                metrics.update(realtime_summary(
                    stats, self.s, None if self.remote_hosts else usable_cores()))
        for name, body in (("stats.json", stats), ("metrics.json", metrics)):
            if name == "metrics.json" and arrays is None:
                continue
            try:
                write_json(self.out / name, body)
            except OSError as err:
                problems.append(output_error(err, self.out / name))
        # what the processes reported, after what happened live; then the file is complete
        self.history.extend(end_lines(stats))
        self.history.close()
        if self.history.error is not None:
            problems.append(output_error(self.history.error, self.history.path))
        result = FleetResult(self.out, metrics, stats, startup_s, run_s)
        if status == "completed" and steps_done != self.s.steps:
            status, reason = "failed", f"the trajectory has {steps_done} of {self.s.steps} steps"
        if status == "completed" and not problems and self.extra_outputs is not None:
            try:
                self.extra_outputs(self.out, result)
            except OSError as err:
                problems.append(output_error(err, self.out))
            except KeyboardInterrupt as err:    # the run is whole; what was being added is not
                failure, status = err, "interrupted"
                reason = f"{_describe(err)} while writing the run's outputs"
        if problems and status == "completed":
            status, reason = "failed", str(problems[0])
        try:
            lost = {"hosts_lost": [{"host": h["host"], "processes": h["processes"]}
                                   for h in self.hosts_lost]} if self.remote_hosts else {}
            if recovered is not None:
                lost["recovered_from_journal"] = recovered
            write_status(self.out, status, steps_done, self.s.steps, reason,
                         engine=metrics.get("engine"), run=self.run, **lost)
        except OSError as err:
            problems.append(output_error(err, self.out / "status.json"))
        where = self.folder.commit(complete=status == "completed")
        result.out = where
        if status == "completed":
            return result
        saved = (f"saved {steps_done} of {self.s.steps} steps ({status}) in "
                 f"{self.folder.describe(where)}")
        if problems:
            saved += "; not saved: " + ", ".join(p.path.name for p in problems)
        if isinstance(failure, KeyboardInterrupt):
            raise FleetInterrupted(str(failure), saved) from failure
        error = FleetError(reason if failure is None or isinstance(failure, (FleetError, OSError))
                           else f"the orchestrator failed: {reason}")
        error.saved = saved
        if failure is None or isinstance(failure, (FleetError, OSError)):
            raise error from failure
        failure.add_note(f"fleet run: {saved}")
        raise failure

    # --- watching -------------------------------------------------------------------------------

    def _dead_process(self) -> str | None:
        for name, p in self.processes.items():
            if name in self.gone:
                continue
            code = p.poll()
            if code is not None and name in self.s.robot_ids and \
                    self.s.on_robot_loss.action == "continue":
                self.gone.add(name)
                self.nemesis.exited(name, code)
                continue
            if code is not None:
                what = {keys.WORLD: "the world", keys.DASHBOARD: "the dashboard"}.get(
                    name, f"robot {name}")
                host = getattr(p, "host", None)
                if host is not None and host.lost:
                    went = next((h["processes"] for h in self.hosts_lost
                                 if h["host"] == host.name), [])
                    return (f"host {host.name} was lost; with it: {', '.join(went)} (its "
                            f"daemon's liveliness token went, and {what} with it)")
                return f"{what} (pid {p.pid}) {describe_exit(code)}; see logs/{name}.log"
        return None

    def _wait_host_news(self, transport: Transport, wait_s: float = 0.5) -> None:
        """Give the news of a host lost (its daemon's token went) a moment to arrive: up to a
        lease and a half while no host is known to be lost (the world may have stopped the run
        on a robot of a killed host before this process's links to that host lapsed)."""
        began = time.monotonic()
        longest = began + 1.5 * DEFAULT_LEASE_MS / 1000
        while (now := time.monotonic()) < longest and (
                now < began + wait_s or not self.hosts_lost):
            self._take(transport.poll(0.05))

    def _dead_processes_note(self, wait_s: float = 0.5) -> str:
        """Which processes have exited, giving a just-killed one a moment to be reaped."""
        deadline = time.monotonic() + wait_s
        while True:
            dead = [f"{'the world' if n == keys.WORLD else 'robot ' + n} (pid {p.pid}) "
                    f"{describe_exit(code)}" for n, p in self.processes.items()
                    if (code := p.poll()) is not None]
            if dead or time.monotonic() > deadline:
                return f"; {'; '.join(dead)}" if dead else ""
            time.sleep(0.02)

    def _wait_released(self, transport: Transport) -> None:
        """Every process ready, before the start: until a SIGUSR1 (a process that dies
        meanwhile ends the run, as before the start)."""
        print(f"fleet run: every process is ready; held before the start; "
              f"`kill -USR1 {os.getpid()}` starts it", file=sys.stderr, flush=True)
        assert self.hold is not None
        while not self.hold.take(most=1):           # any request starts it; later ones wait
            if (dead := self._dead_process()) is not None:
                raise FleetError(f"before the start: {dead}")
            self._take(transport.poll(0.05))
        print("fleet run: released; starting", file=sys.stderr, flush=True)

    def _wait_ready(self, transport: Transport) -> None:
        needed = {keys.WORLD, *self.ids} | ({keys.DASHBOARD} if self.dashboard else set())
        ready: set[str] = set()
        deadline = time.monotonic() + self.start_timeout
        while not needed <= ready:
            if (dead := self._dead_process()) is not None:
                raise FleetError(f"before the start: {dead}")
            if time.monotonic() > deadline:
                raise FleetError(f"the fleet was not ready after {self.start_timeout:.0f} s; "
                                 f"not connected: {', '.join(sorted(needed - ready))}")
            item = transport.poll(0.05)
            if isinstance(item, LivelinessChange) and "/ready/" in item.key:
                (ready.add if item.alive else ready.discard)(keys.last_chunk(item.key))
            elif isinstance(self._take(item), LivelinessChange):
                pass
            elif isinstance(item, Sample) and item.tag == "progress":
                self._progress(transport, item)      # nothing is due yet: counted, dropped
            elif isinstance(item, Sample) and item.tag == "nemesis":
                self._nemesis(transport, item)       # nothing is due yet: refused

    def _watch(self, transport: Transport, control: Any) -> Progress:
        """Until the world reports done or error; a dead process ends the run with an error
        that names it (and the world's account of what it saw, if it sent one)."""
        progress = ProgressLine(self.s.steps, self.show_progress)
        try:
            while True:
                item = self._take(transport.poll(0.1))
                if self.hold is not None:
                    for request in self.hold.take():
                        if self.realtime:
                            progress.note("fleet run: SIGUSR1 ignored: a realtime run follows "
                                          "the wall clock; it cannot be held", always=True)
                            continue
                        command = "release" if request == RELEASE or self.holding else "hold"
                        self.holding = command == "hold"
                        control.put(Control(keys.ORCHESTRATOR, control.next_seq(), time.time(),
                                            command, -1))
                if isinstance(item, Sample) and item.tag == "progress":
                    msg = self._progress(transport, item)
                    if msg is not None:
                        self._note_hold(msg, progress)
                        progress.show(msg.step)
                        if msg.status != "running":
                            return msg
                elif isinstance(item, Sample) and item.tag == "nemesis":
                    self._nemesis(transport, item)
                elif item is None and (dead := self._dead_process()) is not None:
                    world_said = self._world_error(transport)
                    raise FleetError(dead + (f" (the world: {world_said})" if world_said else ""))
        finally:
            progress.end()

    def _take(self, item: Any) -> Any:
        """What every wait of the run does with what it polled: a liveliness change is noted
        (a host's loss above all, whichever wait it arrives in) and statistics are kept for
        the end; the item is returned for the wait's own use."""
        if isinstance(item, LivelinessChange):
            self._note_alive(item)
        elif isinstance(item, Sample) and item.tag == "stats":
            self.stats_samples.append(item)
        return item

    def _note_hold(self, msg: Progress, progress: ProgressLine) -> None:
        """Say when the world holds the run and when it lets it go."""
        if msg.detail == "held" and self.held_at is None:
            self.held_at = msg.step
            self.holding = True
            progress.note(f"fleet run: held before step {msg.step}; "
                          f"`kill -USR1 {os.getpid()}` releases it", always=True)
        elif msg.detail == "released" and self.held_at is not None:
            self.held_at = None
            self.holding = False
            progress.note(f"fleet run: released at step {msg.step}", always=True)

    def _with_hosts_lost(self, transport: Transport, failure: BaseException) -> BaseException:
        """What ended a run across hosts, led by the news of a host lost: the first process to
        notice (the world, a robot waiting for a neighbour, this process) may have seen only
        its own part of it. An interrupt is left as it is."""
        if isinstance(failure, KeyboardInterrupt) or not self.remote_hosts:
            return failure
        try:
            self._wait_host_news(transport)
        except KeyboardInterrupt as err:
            return err
        news = "; ".join(f"host {h['host']} was lost; with it: {', '.join(h['processes'])}"
                         for h in self.hosts_lost)
        if not news or str(failure).startswith(news.split(";", 1)[0]):
            return failure
        if not isinstance(failure, (FleetError, HostError, OSError)):
            failure.add_note(f"fleet run: meanwhile {news}")   # a bug keeps its traceback
            return failure
        error = FleetError(f"{news} ({_describe(failure)})")
        error.__cause__ = failure
        return error

    def _note_alive(self, item: LivelinessChange) -> None:
        if item.key.startswith("fleet/hosts/"):
            self._note_host(keys.last_chunk(item.key), item.alive)
        elif "/alive/" in item.key:
            (self.alive.add if item.alive else self.alive.discard)(keys.last_chunk(item.key))

    def _note_host(self, name: str, alive: bool) -> None:
        """A host's daemon token went: the host and everything on it are gone (its processes
        then read as killed, and the run follows on_robot_loss)."""
        host = self.remote_hosts.get(name)
        if host is None or alive or host.lost:
            return
        host.lost = True
        went = sorted(n for n, h in self.placement.items() if h == name and n in self.processes)
        self.hosts_lost.append({"host": name, "processes": went, "wall": time.time()})
        print(f"fleet run: host {name} was lost; with it: {', '.join(went) or 'nothing'}",
              file=sys.stderr, flush=True)

    def _progress(self, transport: Transport, item: Sample) -> Progress | None:
        """A progress report, if it can be the world's: decoded and tagged with the run key,
        from the world while its token is up, with a known status and a step of this run."""
        msg = transport.decode(item, Progress, keys.WORLD)
        if msg is None:
            return None
        if keys.WORLD not in self.alive:
            reason: str | None = "sender_absent"
        elif msg.seq <= self.progress_seq:      # a report put again: each is taken once
            reason = "duplicate"
        elif msg.status not in ("running", "done", "error"):
            reason = "unexpected"
        elif not 0 <= msg.step <= self.s.steps or msg.steps != self.s.steps:
            reason = "out_of_range"
        else:
            reason = None
        if reason is not None:
            transport.reject(item.key, reason)
            return None
        self.progress_seq = msg.seq
        return msg

    def _nemesis(self, transport: Transport, item: Sample) -> None:
        """A request to the nemesis, if it can be the world's (decoded and tagged with the run
        key, from the world while its token is up): carried out by the nemesis, which obeys
        only the scenario's schedule, or refused (counted by reason, and listed)."""
        request = transport.decode(item, NemesisOp, keys.WORLD)
        if request is None:
            return
        if keys.WORLD not in self.alive:
            transport.reject(item.key, "sender_absent")
            return
        if not self.started:
            self.nemesis.refuse(request, "before_start")
            transport.reject(item.key, "before_start")
            return
        done = self.nemesis.request(request)
        if isinstance(done, str):
            transport.reject(item.key, done)

    def _world_error(self, transport: Transport, wait_s: float = 0.5) -> str | None:
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            item = self._take(transport.poll(0.05))
            if isinstance(item, Sample) and item.tag == "progress":
                msg = transport.decode(item, Progress, keys.WORLD)
                if isinstance(msg, Progress) and msg.status == "error":
                    return msg.detail
        return None

    def _collect_stats(self, transport: Transport, timeout: float = 2.0) -> dict[str, Any]:
        needed = {keys.WORLD, *self.ids} - self.gone
        processes: dict[str, Any] = {}
        deadline = time.monotonic() + timeout
        while not needed <= set(processes) and time.monotonic() < deadline:
            item = self.stats_samples.pop() if self.stats_samples else transport.poll(0.05)
            if isinstance(item, LivelinessChange):
                self._note_alive(item)          # a host lost at the end is news too
            elif isinstance(item, Sample) and item.tag == "stats":
                sender = keys.last_chunk(item.key)
                if sender not in needed | {keys.DASHBOARD}:
                    transport.count_received(item.key)
                    transport.reject(item.key, "unknown_sender")
                    continue
                msg = transport.decode(item, Stats, sender)
                if isinstance(msg, Stats):
                    try:
                        body = json.loads(msg.body)
                    except ValueError:
                        body = None
                    if isinstance(body, dict):
                        processes[sender] = body
                    else:
                        transport.reject(item.key, "malformed")
        own = transport.counters()        # what the orchestrator itself took and refused
        return {"run": self.run, "processes": processes, "orchestrator_messages": own,
                "missing": sorted(needed - set(processes)),
                "links": link_table({**processes, keys.ORCHESTRATOR: own})}


def run_fleet(s: Scenario, out: Path, *, realtime: bool = False, host: Host | None = None,
              zenoh_config: Path | None = None, start_timeout: float | None = None,
              show_progress: bool = True,
              dashboard: DashboardOptions | None = None,
              after_start: Callable[[Transport, str], None] | None = None,
              before_start: Callable[[Transport, str], None] | None = None,
              hosts: dict[str, Host] | None = None, listen: str | None = None,
              connect: tuple[str, ...] | list[str] = (),
              extra_outputs: Callable[[Path, FleetResult], None] | None = None,
              certs: Path | None = None, hold: HoldSwitch | None = None,
              pace: float = 0.0) -> FleetResult:
    """Run the scenario as processes. Raises OutputError (before anything runs) for an `out`
    that cannot be used, FleetError with a clear message on failure and FleetInterrupted on
    SIGINT/SIGTERM, after saving what it could (their `saved` says what, where); in every case
    no process it started is left behind, except a web dashboard that the caller asked for,
    returned in the result for the caller to stop. `after_start(transport, run_id)` is called
    right after the start with the orchestrator's session (every process is connected to it): a
    hook for scripted interventions, such as injecting forged traffic; `before_start` likewise
    once every process is ready, before the start. `extra_outputs(folder, result)` writes more of a completed run into its folder before the
    results are put in place (an OSError fails the run). `certs`: a secure run with the
    certificates of that folder (`fleet certs`). `hold`: a lockstep run held
    before a step from its start and by SIGUSR1 (`orchestrator.run.hold`). `pace`: a lockstep
    run at most this many times real time."""
    return FleetRun(s, out, realtime=realtime, host=host or LocalHost(),
                    zenoh_config=zenoh_config, start_timeout=start_timeout,
                    show_progress=show_progress, dashboard=dashboard,
                    after_start=after_start, before_start=before_start,
                    extra_outputs=extra_outputs, hosts=hosts, listen=listen,
                    connect=connect, certs=certs, hold=hold, pace=pace).execute()


def _describe(failure: BaseException) -> str:
    if isinstance(failure, KeyboardInterrupt):
        return f"interrupted by {failure}" if str(failure) else "interrupted"
    if isinstance(failure, OSError) and failure.filename:
        return f"{failure.filename}: {failure.strerror}"
    if isinstance(failure, FleetError):
        return str(failure)
    return f"{type(failure).__name__}: {failure}"


def link_table(processes: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per (publishing key, receiving process): sent by the publisher, received and
    rejected by that receiver (in all and by the decoder's reason)."""
    sent: dict[str, int] = {}
    for body in processes.values():
        sent.update(body.get("sent", {}))
    rows = []
    for receiver, body in sorted(processes.items()):
        for key, count in sorted(body.get("received", {}).items()):
            reasons = body.get("rejected", {}).get(key, {})
            rows.append({"key": key, "to": receiver, "sent": sent.get(key), "received": count,
                         "rejected": sum(reasons.values()), "rejected_by": dict(reasons)})
    return rows


CPU_BOUND_FRACTION = 0.85
"""A realtime run that missed periods while this share of the machine's cores was busy, by its
own processes or by any work, is told so (`cpu_bound_hint`)."""


def realtime_summary(stats: dict[str, Any], s: Scenario,
                     cores: int | None = None) -> dict[str, Any]:
    """Realtime health. A robot-period is missed when the command the world applied over it was
    not computed from that period's sensing (it was late or lost). Stale-input periods are those
    where a robot computed with a neighbour state older than its sensing; late ticks are loop
    wake-ups more than a quarter period late. With `cores` (every process on this machine,
    which has that many): how many of them the run's processes kept busy, their loops' CPU
    (and the router's) over the world's wall time, since a realtime fleet that wants more than
    the cores give misses periods whatever else is right."""
    procs = stats["processes"]
    world = procs.get(keys.WORLD, {})
    slots = s.steps * len(s.robots)
    agents = [p for name, p in procs.items() if name != keys.WORLD]
    ages = [p["message_age_ms"] for p in agents if "message_age_ms" in p]
    busy: dict[str, Any] = {}
    if cores and world.get("wall_s"):
        cpu = sum(p.get("loop_cpu_s", 0.0) for p in procs.values()) + sum(
            r.get("cpu_s", 0.0) for r in stats.get("routers", {}).values())
        busy = {"cpu_cores_used": cpu / world["wall_s"], "cpu_cores": cores,
                "machine_busy": stats.get("orchestrator", {}).get("machine_busy")}
    return {**busy,
        "missed_periods": world.get("missed_commands", 0),
        "missed_period_fraction": world.get("missed_commands", 0) / slots if slots else 0.0,
        "stale_input_periods": sum(p.get("stale_inputs", 0) for p in agents),
        "late_ticks_world": world.get("late_ticks", 0),
        "late_ticks_agents": sum(p.get("late_ticks", 0) for p in agents),
        "message_age_ms_p50_max": max((a["p50"] for a in ages), default=None),
        "message_age_ms_p99_max": max((a["p99"] for a in ages), default=None),
        "command_age_ms": world.get("command_age_ms"),
    }


def cpu_bound_hint(metrics: dict[str, Any]) -> str | None:
    """What to tell a realtime run that missed periods with the machine's cores busy: by its
    own processes, or by other work on the machine."""
    used, cores = metrics.get("cpu_cores_used"), metrics.get("cpu_cores")
    if used is None or not cores or metrics.get("missed_period_fraction", 0.0) <= 0.01:
        return None
    if used >= CPU_BOUND_FRACTION * cores:
        return (f"the run's processes kept {used:.2f} of this machine's {cores} cores busy: "
                "the cores are the limit (fewer robots, a longer dt, or the fleet over several "
                "hosts)")
    machine = metrics.get("machine_busy")
    if machine is not None and machine >= CPU_BOUND_FRACTION:
        return (f"this machine's cores were {machine * 100:.0f} % busy, the run's processes "
                f"using {used:.2f} of its {cores}: other work on the machine took the CPU the "
                "run needed")
    return None
