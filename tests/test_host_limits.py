"""A `fleet host` daemon is bounded: in a request's size and what its decoding builds, in how
long a reservation of a run that never starts holds its ports and folder, in how many such
runs one client holds, and every refusal is a line of its log naming the peer.

Each daemon here listens on a free loopback port (a peer with multicast scouting off, as
every test session); its client is a Zenoh session of this process linked to it, asking as
`RemoteHost` does (its zid in each query's source info). Memory is the daemon's own, read from
/proc (VmHWM: its peak since it started)."""

from __future__ import annotations

import io
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import msgpack
import pytest

from conftest import ROOT, wait_for
from test_hosts import free_port_range
from orchestrator.hosts.client import HostError, RemoteHost
from orchestrator.hosts.limits import LINES_PER_FLUSH, HostLimits, Peer, RefusalLog, peer_of
from orchestrator.hosts.requests import RPC_VERSION, RequestError, read_request
from orchestrator.run.processes import free_ports
from protocol.session.transport import Transport, session_config
from protocol.wire import keys

MB = 1 << 20


class Daemon:
    """One `fleet host` on 127.0.0.1 in its own session, with a Zenoh session linked to it."""

    def __init__(self, tmp_path: Path, ports: int = 20, *options: str) -> None:
        port, = free_ports(1)
        first = free_port_range(ports)
        self.ports = range(first, first + ports)
        self.workdir = tmp_path / "host-files"
        self.log_path = tmp_path / "host.log"
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "orchestrator.cli", "host", "--name", "h1", "--listen",
                 f"tcp/127.0.0.1:{port}", "--ports", f"{first}-{first + ports - 1}",
                 "--workdir", str(self.workdir), *options], cwd=ROOT, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True)
        self.sessions: list[Transport] = []
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.host = self.client()

    def client(self) -> RemoteHost:
        """A RemoteHost on a new session of its own (another client), once it is answered."""
        transport = Transport(session_config([], [self.endpoint]), None)
        self.sessions.append(transport)
        host = RemoteHost("h1")
        host.attach(transport)

        def up() -> bool:
            assert self.proc.poll() is None, self.log()
            try:
                host.hello(timeout=0.5)
                return True
            except HostError:
                return False
        wait_for(up, 20, "the daemon to answer")
        return host

    def ask(self, payload: bytes, timeout: float = 5.0, named: bool = True) -> list[dict]:
        replies = self.sessions[0].query(keys.host_rpc("h1"), payload, timeout, named=named)
        return [msgpack.unpackb(r, raw=False) for r in replies]

    def zid(self, host: RemoteHost | None = None) -> str:
        return str((host or self.host).transport.session.zid())

    def memory_mb(self, field: str = "VmHWM") -> float:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024
        raise AssertionError(f"no {field} for the daemon")

    def log(self) -> str:
        return self.log_path.read_text()

    def wait_for_log(self, pattern: str, timeout: float = 10.0) -> re.Match:
        wait_for(lambda: re.search(pattern, self.log()), timeout, f"a log line {pattern!r}",
                 what_else=lambda: self.log()[-2000:])
        found = re.search(pattern, self.log())
        assert found is not None
        return found

    def close(self) -> None:
        for transport in self.sessions:
            transport.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)


@pytest.fixture
def daemon_with(tmp_path):
    started: list[Daemon] = []

    def start(*options: str, ports: int = 20) -> Daemon:
        started.append(Daemon(tmp_path, ports, *options))
        return started[-1]
    yield start
    for daemon in started:
        daemon.close()


def request(op: str, **fields) -> bytes:
    return msgpack.packb({"version": RPC_VERSION, "op": op, **fields}, use_bin_type=True)


# --- in this process ----------------------------------------------------------------------------


def test_a_request_is_read_by_its_length_then_strictly_by_type() -> None:
    limits = HostLimits(max_request_bytes=1000, max_rules_bytes=5000)
    assert read_request(request("reserve", run="run-1", names=["r1"]), 40, limits,
                        False).names == ["r1"]
    with pytest.raises(RequestError, match="a request of 2000 bytes: at most 1000"):
        read_request(None, 2000, limits, False)       # too long to be copied: never looked at
    refused = {
        "an unknown field": request("hello", pad=[{}] * 100),
        "a bool for an int": msgpack.packb({"version": True, "op": "hello"}),
        "a run id with a newline": request("reserve", run="run-1\n", names=["r1"]),
        "a map among names": request("reserve", run="run-1", names=[{}]),
        "no names": request("reserve", run="run-1", names=[]),
        "a nested spec": request("spawn", run="run-1", spec={"connect": [[{}]]}, key=b"k" * 32),
        "a short key": request("spawn", run="run-1", spec={}, key=b"k"),
        "an unknown op": request("shell", command="ls"),
        "an op of maps": msgpack.packb({"version": RPC_VERSION, "op": [{}] * 1000}),
        "not msgpack": b"\xc1",
        "nesting too deep to follow": b"\x91" * 100_000,
    }
    for what, payload in refused.items():
        try:
            read_request(payload, len(payload), limits, False)
        except RequestError:
            continue
        pytest.fail(f"{what}: not refused")
    rules = request("router", run="run-1", connect=[],
                    rules={"enabled": True, "rules": [{"id": "x" * 50}] * 40})
    assert 1000 < len(rules) < 5000
    assert read_request(rules, len(rules), limits, True).rules["enabled"] is True
    with pytest.raises(RequestError, match="at most 1000"):           # a plain host's bound
        read_request(rules, len(rules), limits, False)
    big_hello = request("hello", pad=b"x" * 2000)
    with pytest.raises(RequestError, match=f"a hello request of {len(big_hello)} bytes: at "
                                           "most 1000"):
        read_request(big_hello, len(big_hello), limits, True)     # the rules' bound is theirs


def test_refusals_are_lines_at_most_so_many_a_flush_and_a_peer_not_linked_is_unnamed() -> None:
    def linked(zid: str) -> list[str]:
        return ["tcp/10.0.0.1:51624"] if zid == "ab12" else []
    assert peer_of("ab12", linked) == Peer("ab12", "zid ab12 at tcp/10.0.0.1:51624")
    assert peer_of("ffff", linked).client == peer_of(None, linked).client == "unnamed"
    assert "says zid 'ffff', not linked here" in peer_of("ffff", linked).shown
    out = io.StringIO()
    log = RefusalLog("h1", out)
    for i in range(LINES_PER_FLUSH + 5):
        log.refused(Peer("ab12", "zid ab12"), "reserve", f"no {i}\n" + "x" * 1000)
    log.flush()
    lines = out.getvalue().splitlines()
    assert len(lines) == LINES_PER_FLUSH + 1 and log.count == LINES_PER_FLUSH + 5
    assert lines[0].startswith("host h1: refused reserve from zid ab12: no 0 xxx")
    assert len(lines[0]) < 400                                # the reason is cut
    assert lines[-1] == f"host h1: 5 more refusals not logged (at most {LINES_PER_FLUSH} lines " \
                        "at a time)"


# --- a daemon -----------------------------------------------------------------------------------


def test_reservations_that_never_start_expire_giving_back_their_ports_and_folders(
        daemon_with) -> None:
    """20 runs reserve 5 ports each of a 20-port range, and never start: the range is full
    after the 4th, and free again once they expire (1.5 s here), their folders gone."""
    daemon = daemon_with("--reservation-timeout", "1.5", "--max-reservations", "100")
    host = daemon.host
    taken = {}
    for i in range(20):
        try:
            taken[f"idle-{i}"] = host.reserve(f"idle-{i}", [f"r{k}" for k in range(5)])
        except HostError as err:
            assert "no free port left" in str(err)
    assert len(taken) == 4
    assert {int(e.rsplit(":", 1)[1]) for eps in taken.values() for e in eps.values()} == set(
        daemon.ports)
    assert sorted(p.name for p in daemon.workdir.iterdir()) == sorted(taken)   # no folder more
    wait_for(lambda: not any(daemon.workdir.iterdir()), 10, "the idle runs' folders to go",
             what_else=lambda: sorted(p.name for p in daemon.workdir.iterdir()))
    for run in taken:
        daemon.wait_for_log(rf"run {run} torn down \(its reservation expired: not started "
                            r"within 1\.5 s\)")
    assert host.hello()["runs"] == {}
    again = host.reserve("busy-1", [f"r{k}" for k in range(20)])       # the whole range
    assert {int(e.rsplit(":", 1)[1]) for e in again.values()} == set(daemon.ports)
    with pytest.raises(HostError, match=r"nothing of it on this host \(its reservation "
                                        r"expired: not started within 1\.5 s\)"):
        host.call("state", run="idle-0", name="r0")


def test_an_oversize_request_is_refused_by_its_length_logged_and_costs_no_memory(
        daemon_with) -> None:
    """1 MiB at most by default. 3 MB: refused with a reply and a log line naming the asker;
    64 MB: Zenoh drops it while reassembling it, unanswered. The daemon's peak memory grows by
    a few MB (today's daemon: decoded both, 130 MB for the 64 MB one, and answered them)."""
    daemon = daemon_with()
    zid = daemon.zid()
    peak, resident = daemon.memory_mb(), daemon.memory_mb("VmRSS")
    oversize = request("hello", pad=b"x" * (3 * MB))
    reply, = daemon.ask(oversize)
    why = f"a request of {len(oversize)} bytes: at most {MB} here"
    assert reply == {"ok": False, "error": why}
    line = daemon.wait_for_log(rf"host h1: refused a request from zid (\w+) at (\S+): {why}")
    assert line[1] == zid and line[2].startswith("tcp/127.0.0.1:")
    assert daemon.ask(request("hello", pad=b"x" * (64 * MB)), timeout=3.0) == []
    assert daemon.host.hello()["name"] == "h1"              # and it goes on
    assert daemon.memory_mb() - peak < 16, (peak, daemon.memory_mb())
    assert daemon.memory_mb("VmRSS") - resident < 16
    # one that names no session linked here is logged as such
    daemon.ask(request("hello", pad=b"x" * (2 * MB)), named=False)
    daemon.wait_for_log(r"refused a request from an unnamed peer \(no source info\)")


def test_a_small_request_that_would_expand_is_refused_before_it_is_built(daemon_with) -> None:
    """Under 1 MiB each, as maps and arrays of 10^5-10^6 empty maps (a million dicts would be
    80 MB): every one refused, logged, and the daemon's peak memory grows by a few MB."""
    daemon = daemon_with()
    peak = daemon.memory_mb()
    bombs = {
        "hello": request("hello", pad=[{}] * 900_000),
        "reserve": request("reserve", run="run-1", names=[{}] * 900_000),
        "spawn": request("spawn", run="run-1", key=b"k" * 32,
                         spec={"connect": [[{}] * 900] * 1000}),
        "time": request("time", pad={f"k{i}": {} for i in range(100_000)}),
    }
    for op, payload in bombs.items():
        assert len(payload) < MB
        reply, = daemon.ask(payload)
        assert not reply["ok"] and f"malformed {op} request" in reply["error"], reply
        daemon.wait_for_log(rf"refused {op} from zid {daemon.zid()} at tcp/127.0.0.1:\d+: "
                            rf"malformed {op} request")
    assert daemon.memory_mb() - peak < 16, (peak, daemon.memory_mb())


def test_one_client_may_hold_so_many_runs_reserved_and_not_started(daemon_with) -> None:
    """--max-reservations 3: a client's 4th run is refused (its reserve of a run it holds is
    not a new one), logged with its zid; another session is another client."""
    daemon = daemon_with("--max-reservations", "3")
    first, other = daemon.host, daemon.client()
    for i in range(3):
        first.reserve(f"run-{i}", ["r1"])
    first.reserve("run-0", ["r1", "r2"])                      # a run it holds already
    with pytest.raises(HostError, match=r"3 runs of this client reserved here and not "
                                        r"started: at most 3"):
        first.reserve("run-3", ["r1"])
    daemon.wait_for_log(rf"host h1: refused reserve from zid {daemon.zid(first)} at "
                        rf"tcp/127.0.0.1:\d+: 3 runs of this client reserved here and not "
                        rf"started: at most 3")
    assert not (daemon.workdir / "run-3").exists()
    other.reserve("run-3", ["r1"])
    assert sorted(first.hello()["runs"]) == ["run-0", "run-1", "run-2", "run-3"]
    first.teardown("run-1")                                  # one given back: room for one
    first.reserve("run-4", ["r1"])


def test_the_limits_are_options_with_their_defaults_in_the_help() -> None:
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "host", "--help"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    text = " ".join(done.stdout.split())
    limits = HostLimits()
    for option, default in (("--max-request-bytes", limits.max_request_bytes),
                            ("--max-rules-bytes", limits.max_rules_bytes),
                            ("--reservation-timeout", f"{limits.reservation_timeout_s:g}"),
                            ("--max-reservations", limits.max_reservations)):
        assert option in text and f"default {default}" in text, option
    bad = subprocess.run([sys.executable, "-m", "orchestrator.cli", "host", "--name", "h1",
                          "--listen", "tcp/127.0.0.1:1", "--reservation-timeout", "0"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--reservation-timeout: in (0, 86400] s" in bad.stderr
