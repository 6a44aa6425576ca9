"""Where a run's processes go and how they reach each other: four topologies with one interface.

- `LocalTopology`: every process on this machine, each pair that talks connected directly
  (peers do not route for each other with gossip off: the world and every robot dial the
  orchestrator, every robot the world, and each edge of the communication graph once);
- `HostsTopology`: the same links across `fleet host` daemons, placed by the scenario;
- `SecureLocalTopology`: every process, the orchestrator too, a client of one router over
  mutual TLS with its own certificate, listening nowhere; the router applies access rules made
  from the scenario (`access_rules.json5`);
- `SecureHostsTopology`: a router of the run on every host, each dialling the routers of the
  hosts before it; the processes are clients of their host's router.

A run calls, in order: `check` (before anything, even the run folder), `prepare` (routers, and
the daemons' session of a secure run across hosts), `session` (the orchestrator's own),
`endpoints` (on that session: where each process listens); once every process has stopped,
still on the session, `collect`, `stop_routers(session_open=True)` and `release_hosts`; after
it `stop_routers(session_open=False)`; and `teardown` in every case.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from orchestrator.hosts.client import HostError
from orchestrator.hosts.daemon import ROUTER
from orchestrator.run.outcome import FleetError
from orchestrator.run.processes import Host, LocalHost
from orchestrator.security.certs import LOCAL_HOST, host_identity
from orchestrator.security.secure_run import (ROUTER_START_S, LocalRouter, SecureRunError,
                                              check_identities, local_identities,
                                              write_access_rules)
from protocol.atomic_files import write_bytes
from protocol.journal import JOURNAL_FILE
from protocol.scenario.spec import Scenario
from protocol.session.tls_files import Tls
from protocol.session.transport import (Transport, secure_client_config, secure_peer_config,
                                        session_config)
from protocol.wire import keys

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


class Topology:
    """Local processes, plain links. The other topologies change what differs."""

    secure = False

    def __init__(self, s: Scenario, run: str, host: Host, hosts: dict[str, Host] | None,
                 listen: str | None, connect: tuple[str, ...], zenoh_config: Path | None,
                 certs: Path | None, dashboard: bool) -> None:
        self.scenario = s
        self.run = run
        self.listen = listen
        self.connect = connect
        self.zenoh_config = zenoh_config
        self.certs = certs
        self.dashboard = dashboard
        self.ids = list(s.robot_ids)
        self.hosts: dict[str, Host] = dict(hosts) if hosts else {host.name: host}
        self.placement = place(s, list(hosts), dict(s.placement), self.ids) if hosts else \
            {n: host.name for n in (keys.WORLD, keys.DASHBOARD, *self.ids)}
        self.clock_offsets: dict[str, float] = {}     # host -> its clock minus ours [s]
        self.host_info: dict[str, dict[str, Any]] = {}
        self.hosts_lost: list[dict[str, Any]] = []
        self.router_endpoint: dict[str, str] = {}     # host -> its router's endpoint
        self.own_endpoint = ""

    # --- where things are ----------------------------------------------------------------------

    @property
    def remote_hosts(self) -> dict[str, Any]:
        return {n: h for n, h in self.hosts.items() if getattr(h, "remote", False)}

    def is_local(self, name: str) -> bool:
        return not getattr(self.hosts[self.placement[name]], "remote", False)

    def host_of(self, name: str) -> Host:
        return self.hosts[self.placement[name]]

    def placed_on(self, host: str) -> list[str]:
        """What the placement puts on `host`, in its order (world, dashboard, robots)."""
        return [n for n, h in self.placement.items() if h == host]

    def lose_host(self, name: str, processes: set[str]) -> list[str] | None:
        """A host's daemon token went: the host and everything on it (of `processes`) are
        gone. Returns what went with it, or None if that was known (or is no host of ours)."""
        host = self.remote_hosts.get(name)
        if host is None or host.lost:
            return None
        host.lost = True
        went = sorted(n for n in self.placed_on(name) if n in processes)
        self.hosts_lost.append({"host": name, "processes": went, "wall": time.time()})
        return went

    # --- the steps of a run --------------------------------------------------------------------

    def check(self) -> None:
        """What makes the run impossible, found before anything is made (FleetError)."""

    def prepare(self, out: Path, record_pid: Callable[[str, int], None]) -> None:
        """What must run before the orchestrator's session (routers)."""

    def session(self, key: bytes) -> Transport:
        """The orchestrator's session."""
        self.own_endpoint = LocalHost().reserve(self.run, [keys.ORCHESTRATOR])[keys.ORCHESTRATOR]
        config = session_config([self.own_endpoint], list(self.connect),
                                user_config=self.zenoh_config)
        return Transport(config, key)

    def endpoints(self, transport: Transport) -> dict[str, str]:
        """On the orchestrator's session: watch the hosts, and give each process the endpoint
        it listens on (none in a secure run: routers carry it)."""
        transport.watch_liveliness(keys.all_hosts())
        if not self.host_info:
            self.prepare_hosts(transport)
        endpoint = {keys.ORCHESTRATOR: self.own_endpoint}
        for host_name, host in self.hosts.items():
            placed = [n for n in (keys.WORLD, keys.DASHBOARD, *self.ids)
                      if self.placement[n] == host_name]
            if placed:
                endpoint.update(host.reserve(self.run, placed))
        return endpoint

    def client_of_router(self, name: str) -> tuple[list[str], dict[str, Any]] | None:
        """A secure run: what process `name` dials (its host's router) and its TLS files; None
        when it dials its peers."""
        return None

    def collect(self, out: Path, started: set[str]) -> dict[str, Any]:
        """What processes on remote hosts left there (every log, and the world's results)
        into the run folder on this machine, as a single-host run leaves them."""
        for name, host in self.remote_hosts.items():
            placed = [n for n in self.placed_on(name) if n in started]
            info = self.host_info.setdefault(name, {})
            info["processes"] = placed
            if host.lost:
                info["lost"] = True
                continue
            try:
                for process in placed:
                    self._fetch_logs(host, out, process)
                    if process == keys.WORLD:
                        self._fetch_world(host, out)
            except HostError as err:
                info["fetch_error"] = str(err)
        return self.host_info

    def _fetch_logs(self, host: Any, out: Path, process: str) -> None:
        for what, path in (("log", f"logs/{process}.log"),
                           ("restart_log", f"logs/{process}.restart.log")):
            data = host.fetch(self.run, process, what)
            if data is not None:
                write_bytes(out / path, data)

    def _fetch_world(self, host: Any, out: Path) -> None:
        for what, path in (("trajectory", "trajectory.npz"),
                           ("world_stats", "stats/world.json"), ("journal", JOURNAL_FILE)):
            if what == "journal" and (out / "trajectory.npz").exists():
                continue            # only a world that died leaves one
            data = host.fetch(self.run, keys.WORLD, what)
            if data is not None:
                write_bytes(out / path, data)

    def stop_routers(self, session_open: bool) -> dict[str, Any] | None:
        """What the routers denied, as they stop (after every process); None: no router to
        stop at this point. The hosts' routers stop while the orchestrator's session is open
        (before the hosts let go of the run), a local one after it closed (the session is its
        client)."""
        return None

    def release_hosts(self) -> None:
        """Every host lets go of the run (once; the plain hosts' client needs the session)."""
        if getattr(self, "_released", False):
            return
        self._released = True
        for host in self.hosts.values():
            close = getattr(host, "close", None)     # this machine's robot launcher
            if close is not None:
                close()
        for name, host in self.remote_hosts.items():
            if not host.lost and name in self.host_info:      # it answered: it may hold some
                try:
                    host.teardown(self.run)
                except Exception:      # noqa: BLE001 (a HostError, or its session is closed)
                    # a daemon this process cannot reach tears the run down itself when the
                    # orchestrator's token goes
                    pass

    def teardown(self) -> None:
        """Nothing of the run left anywhere (called in every case; after a normal end only
        what was not stopped yet)."""
        self.release_hosts()

    def prepare_hosts(self, transport: Transport) -> None:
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
                        raise FleetError(
                            f"host {name} is not up (placed on it: "
                            f"{', '.join(sorted(self.placed_on(name)))}): {err}; start `fleet host "
                            f"--name {name} ...` there and pass its endpoint with "
                            f"--connect") from None
            offset = host.clock_offset()
            self.clock_offsets[name] = offset.offset_s
            self.host_info[name] = {"address": hello.get("address"), "pid": hello.get("pid"),
                                    "secure": bool(hello.get("secure")),
                                    "clock_offset_s": offset.offset_s,
                                    "clock_offset_uncertainty_s": offset.rtt_s / 2,
                                    "rtt_s": offset.rtt_s, "samples": offset.samples}


class LocalTopology(Topology):
    """Every process on this machine, plain links on loopback (or the user's Zenoh config)."""


class HostsTopology(Topology):
    """Processes on `fleet host` daemons, plain links; the orchestrator listens where the hosts
    can reach it."""

    def check(self) -> None:
        if self.listen is None:
            raise FleetError("a run on other hosts needs --listen: an endpoint of this "
                             "machine that the hosts can reach, e.g. tcp/10.0.0.1:7500")

    def session(self, key: bytes) -> Transport:
        assert self.listen is not None
        self.own_endpoint = self.listen
        config = session_config([self.listen], list(self.connect),
                                user_config=self.zenoh_config)
        return Transport(config, key)


class _Secure(Topology):
    secure = True

    def _check_identities(self, names: list[str]) -> None:
        assert self.certs is not None
        try:            # on other hosts, each host checks the files of what it starts
            self.tls = check_identities(self.certs, names)
        except SecureRunError as err:
            raise FleetError(str(err)) from None

    def endpoints(self, transport: Transport) -> dict[str, str]:
        for name in self.remote_hosts:          # the routers allow exact keys only
            transport.watch_liveliness(keys.host(name))
        return {}

    def client_of_router(self, name: str) -> tuple[list[str], dict[str, Any]]:
        extra: dict[str, Any] = {"secure": True}
        if self.is_local(name):
            assert self.certs is not None
            tls = Tls.of(self.certs, name)
            extra.update(tls_ca=str(tls.ca), tls_cert=str(tls.cert), tls_key=str(tls.key))
        return [self.router_endpoint[self.placement[name]]], extra


class SecureLocalTopology(_Secure):
    """Every process a client of one router on this machine, over mutual TLS."""

    router: LocalRouter | None = None

    def check(self) -> None:
        self._check_identities(local_identities(self.scenario, self.dashboard))

    def prepare(self, out: Path, record_pid: Callable[[str, int], None]) -> None:
        """Certificates first (checked), the rules into the run folder, then the router."""
        rules = write_access_rules(out, self.scenario, self.run, [LOCAL_HOST])
        port = LocalHost().reserve(self.run, ["router"])["router"].rsplit(":", 1)[1]
        try:
            self.router = LocalRouter.start(out, rules, self.tls[host_identity(LOCAL_HOST)],
                                            f"tls/127.0.0.1:{port}")
        except SecureRunError as err:
            raise FleetError(str(err)) from None
        record_pid("router", self.router.pid)
        self.router_endpoint = {name: self.router.endpoint for name in self.hosts}

    def session(self, key: bytes) -> Transport:
        assert self.router is not None
        config = secure_client_config([self.router.endpoint], self.tls[keys.ORCHESTRATOR])
        return Transport(config, key, exact_keys=True)

    def stop_routers(self, session_open: bool) -> dict[str, Any] | None:
        if self.router is None or session_open:
            return None
        return {LOCAL_HOST: self.router.stop() or {"error": "no count"}}

    def teardown(self) -> None:
        super().teardown()
        if self.router is not None:
            self.router.stop()      # already stopped after a normal end; never left behind


class SecureHostsTopology(_Secure):
    """Across hosts: the orchestrator reaches the daemons' own routers over mutual TLS (a peer
    that listens nowhere); each host starts a router of this run with the rules; the run's
    processes are clients of their host's router, the orchestrator of the first host's."""

    daemons: Transport | None = None

    def check(self) -> None:
        self._check_identities([keys.ORCHESTRATOR])
        if self.listen is not None:
            raise FleetError("a secure run listens nowhere on this machine: drop --listen "
                             "(the hosts' routers carry the run)")
        plain = [e for e in self.connect if not e.startswith("tls/")]
        if plain or not self.connect:
            raise FleetError(f"a secure run on other hosts reaches their daemons over tls/ "
                             f"endpoints: --connect {plain[0] if plain else '(none given)'}")

    def prepare(self, out: Path, record_pid: Callable[[str, int], None]) -> None:
        names = list(self.remote_hosts)
        rules = write_access_rules(out, self.scenario, self.run, names)
        self.daemons = Transport(secure_peer_config(list(self.connect),
                                                    self.tls[keys.ORCHESTRATOR]),
                                 None, exact_keys=True)
        # the daemons tear this run down when this token goes (the orchestrator died)
        self.daemons.declare_token(keys.alive(self.run, keys.ORCHESTRATOR))
        self.prepare_hosts(self.daemons)
        plain = [n for n, info in self.host_info.items() if not info.get("secure")]
        if plain:
            raise FleetError(f"host {plain[0]} is not secure: start its daemon with "
                             f"--certs DIR (or run with --insecure)")
        try:
            for name in names:      # every identity's files, before anything starts
                placed = [p for p in self.placed_on(name)
                          if p != keys.DASHBOARD or self.dashboard]
                self.hosts[name].call("check_identities", names=placed)
            for name in names:
                host = self.hosts[name]
                endpoint = host.reserve(self.run, [ROUTER])[ROUTER]
                host.call("router", timeout=ROUTER_START_S + 5.0, run=self.run,
                          rules=rules, connect=list(self.router_endpoint.values()))
                self.router_endpoint[name] = endpoint
        except HostError as err:
            raise FleetError(str(err)) from None

    def session(self, key: bytes) -> Transport:
        first = self.router_endpoint[next(iter(self.remote_hosts))]
        config = secure_client_config([first], self.tls[keys.ORCHESTRATOR])
        return Transport(config, key, exact_keys=True)

    def stop_routers(self, session_open: bool) -> dict[str, Any] | None:
        if not session_open:
            return None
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

    def teardown(self) -> None:
        super().teardown()       # the routers too; already done after a normal end
        if self.daemons is not None:
            self.daemons.close()
            self.daemons = None


def topology_for(s: Scenario, run: str, host: Host, hosts: dict[str, Host] | None,
                 listen: str | None, connect: tuple[str, ...], zenoh_config: Path | None,
                 certs: Path | None, dashboard: bool) -> Topology:
    remote = any(getattr(h, "remote", False) for h in (hosts or {}).values())
    kind = {(False, False): LocalTopology, (False, True): HostsTopology,
            (True, False): SecureLocalTopology, (True, True): SecureHostsTopology}[
        (certs is not None, remote)]
    return kind(s, run, host, hosts, listen, connect, zenoh_config, certs, dashboard)
