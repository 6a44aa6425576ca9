"""Several hosts on one machine for tests: Linux network namespaces joined by a bridge.

`NetnsHosts` creates one namespace per host and one for the bridge (every name carries this
process's pid, so concurrent test runs do not meet), gives each host an address of a private
test range (10.213.<k>.0/24) that exists only inside those namespaces, starts a `fleet host`
daemon in each, and removes everything on exit: the daemons (SIGTERM, then SIGKILL), any
process still in a namespace (counted first, so a test can assert there was none), the
namespaces. Nothing is ever sent to any other address. Needs root and iproute2."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from orchestrator.security.certs import HOSTS_FOLDER, ORCHESTRATOR_FOLDER

ROOT = Path(__file__).resolve().parents[1]
DAEMON_PORT = 7447
ORCHESTRATOR_PORT = 7500


def why_not_available() -> str | None:
    """None if namespaces can be made here, else the reason (for a skip)."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "network namespaces need iproute2 (`ip`)"
    probe = f"flprobe{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"cannot create a network namespace: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


@dataclass
class NetnsHosts:
    count: int
    workdir: Path
    tag: str = field(default_factory=lambda: f"fl{os.getpid() % 100000}")
    subnet: int = field(default_factory=lambda: 1 + os.getpid() % 250)
    certs: Path | None = None
    """Secure hosts: their daemons' certificate folder (`fleet certs`); tls/ endpoints."""
    machine_folders: bool = False
    """With `certs`: each daemon gets its host's own folder (`certs/hosts/<name>`) and the
    orchestrator's side its own (`certs/orchestrator`), as `fleet certs --hosts` writes them,
    instead of the whole set."""
    daemons: dict[str, subprocess.Popen] = field(default_factory=dict)
    left_behind: dict[str, list[int]] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return [f"h{i}" for i in range(1, self.count + 1)]

    def namespace(self, host: str) -> str:
        return f"{self.tag}-{host}"

    def address(self, host: str) -> str:
        return f"10.213.{self.subnet}.{self.names.index(host) + 1}"

    def endpoint(self, host: str) -> str:
        return f"{'tls' if self.certs else 'tcp'}/{self.address(host)}:{DAEMON_PORT}"

    @property
    def orchestrator_endpoint(self) -> str:
        return f"tcp/{self.address(self.names[0])}:{ORCHESTRATOR_PORT}"

    def certs_of(self, host: str | None) -> Path:
        """The certificate folder a host's daemon (None: the orchestrator's side) is given."""
        assert self.certs is not None
        if not self.machine_folders:
            return self.certs
        return self.certs / (f"{HOSTS_FOLDER}/{host}" if host is not None else
                             ORCHESTRATOR_FOLDER)

    def connect_args(self) -> list[str]:
        args = []
        for host in self.names:
            args += ["--connect", self.endpoint(host)]
        return args

    def __enter__(self) -> "NetnsHosts":
        bridge = f"{self.tag}-br"
        try:
            _ip("netns", "add", bridge)
            _ip("-n", bridge, "link", "add", "br0", "type", "bridge")
            _ip("-n", bridge, "link", "set", "br0", "up")
            for i, host in enumerate(self.names, start=1):
                ns = self.namespace(host)
                _ip("netns", "add", ns)
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("link", "add", f"{self.tag}v{i}", "netns", ns, "type", "veth", "peer",
                    "name", f"{self.tag}p{i}", "netns", bridge)
                _ip("-n", ns, "addr", "add", f"{self.address(host)}/24", "dev", f"{self.tag}v{i}")
                _ip("-n", ns, "link", "set", f"{self.tag}v{i}", "up")
                _ip("-n", bridge, "link", "set", f"{self.tag}p{i}", "master", "br0", "up")
            for host in self.names:
                self.start_daemon(host)
            self.wait_for_daemons()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def run_in(self, host: str, argv: list[str], **popen: object) -> subprocess.Popen:
        """Start a command inside a host's namespace (its own session, so it can be signalled
        as a group)."""
        return subprocess.Popen(["ip", "netns", "exec", self.namespace(host), *argv],
                                cwd=ROOT, start_new_session=True, **popen)  # type: ignore[arg-type]

    def start_daemon(self, host: str) -> None:
        log = open(self.workdir / f"{host}.daemon.log", "ab")
        self.daemons[host] = self.run_in(
            host, [sys.executable, "-m", "orchestrator.cli", "host", "--name", host,
                   "--listen", self.endpoint(host), "--ports", "17000-17099",
                   "--workdir", str(self.workdir / f"{host}-files"),
                   *(["--certs", str(self.certs_of(host))] if self.certs else [])],
            stdout=log, stderr=subprocess.STDOUT)

    def wait_for_daemons(self, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            listed = subprocess.run(
                ["ip", "netns", "exec", self.namespace(self.names[0]), sys.executable, "-m",
                 "orchestrator.cli", "hosts", "--timeout", "1", *self.connect_args(),
                 *(["--certs", str(self.certs_of(None))] if self.certs else [])],
                cwd=ROOT, capture_output=True, text=True)
            up = {line.split()[0] for line in listed.stdout.splitlines() if line.strip()}
            if set(self.names) <= up:
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"host daemons not up after {timeout} s: "
                                   f"{sorted(set(self.names) - up)}; {listed.stderr.strip()}")

    def pids_in(self, host: str) -> list[int]:
        done = subprocess.run(["ip", "netns", "pids", self.namespace(host)],
                              capture_output=True, text=True)
        return [int(p) for p in done.stdout.split()]

    def run_processes_in(self, host: str) -> list[int]:
        """Live processes in a host's namespace other than its daemon (`ip netns exec` becomes
        the daemon)."""
        daemon = self.daemons.get(host)
        own = {daemon.pid} if daemon is not None else set()
        found = []
        for pid in self.pids_in(host):
            if pid in own:
                continue
            try:
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if state != "Z":
                found.append(pid)
        return found

    def kill_host(self, host: str) -> None:
        """SIGKILL a host's daemon and everything in its namespace, as a machine that dies."""
        for pid in self.pids_in(host):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self.daemons[host].wait(5)

    def __exit__(self, *exc: object) -> None:
        for daemon in self.daemons.values():
            if daemon.poll() is None:
                daemon.send_signal(signal.SIGTERM)
        for daemon in self.daemons.values():
            try:
                daemon.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(daemon.pid, signal.SIGKILL)
                daemon.wait(5)
        for host in self.names:
            pids = self.pids_in(host)
            if pids:
                self.left_behind[host] = pids
                for pid in pids:
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
        for host in self.names:
            subprocess.run(["ip", "netns", "del", self.namespace(host)], capture_output=True)
        subprocess.run(["ip", "netns", "del", f"{self.tag}-br"], capture_output=True)
