"""The secure topology of a run on this machine: certificates checked first, the access rules
written for audit, and a router process that every fleet process is a client of.

Every process gets the paths of its own identity's files from the certificate folder (`fleet
certs`; keys owner-only), on its command line: paths, never content. A missing or unreadable
file stops the run before anything starts, naming the file.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from orchestrator.security.certs import LOCAL_HOST, host_identity
from protocol.session.access_rules import access_control
from protocol.atomic_files import write_text
from protocol.scenario.spec import Scenario
from protocol.session.tls_files import Tls, TlsFilesError
from protocol.shell import process_state
from protocol.session.transport import router_config

ROUTER_START_S = 15.0
ACCESS_RULES_FILE = "access_rules.json5"


class SecureRunError(Exception):
    """The secure run cannot start; the message names the file or what is missing."""


def check_identities(certs: Path, names: list[str]) -> dict[str, Tls]:
    """Each identity's TLS files, every one checked (the first problem is raised)."""
    out = {}
    for name in names:
        tls = Tls.of(certs, name)
        try:
            tls.check()
        except TlsFilesError as err:
            raise SecureRunError(f"certificate of {name}: {err}") from None
        out[name] = tls
    return out


def write_access_rules(out: Path, s: Scenario, run: str, hosts: list[str]) -> dict[str, Any]:
    """The rules the routers enforce, as they are given to Zenoh, in the run folder."""
    rules = access_control(s, run, hosts, [host_identity(h) for h in hosts])
    write_text(out / ACCESS_RULES_FILE, json.dumps(rules, indent=1) + "\n")
    return rules


def _accepting(address: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.settimeout(0.2)
        return sock.connect_ex((address, port)) == 0


@dataclass
class LocalRouter:
    """The router process of a secure run on one machine."""

    popen: subprocess.Popen
    endpoint: str
    denials_path: Path
    log: Any

    @classmethod
    def start(cls, out: Path, rules: dict[str, Any], tls: Tls, endpoint: str,
              connect: list[str] = (), name: str = LOCAL_HOST,
              token: str | None = None) -> "LocalRouter":
        """A router listening on `endpoint` (tls/ADDRESS:PORT) with the run's rules, dialling
        the routers at `connect`; its config in `out/router.json`, its log in
        `out/logs/router.log`, what it denied in `out/stats/router-<name>.json` at its stop.
        Returns once it accepts connections."""
        address, port = endpoint.split("/", 1)[1].rsplit(":", 1)
        config = router_config([endpoint], list(connect), tls, rules)
        config_path = out / "router.json"
        write_text(config_path, json.dumps(config, indent=1))
        denials = out / "stats" / f"router-{name}.json"
        denials.parent.mkdir(parents=True, exist_ok=True)
        (out / "logs").mkdir(parents=True, exist_ok=True)
        log = open(out / "logs" / "router.log", "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1", FLEET_PARENT_PID=str(os.getpid()))
        popen = subprocess.Popen(
            [sys.executable, "-m", "orchestrator.security.router", "--config", str(config_path),
             "--denials", str(denials)] + (["--token", token] if token else []),
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            process_group=0, env=env)       # a group, not a session: see orchestrator.run.processes
        router = cls(popen, endpoint, denials, log)
        deadline = time.monotonic() + ROUTER_START_S
        while not _accepting(address, int(port)):
            if popen.poll() is not None or time.monotonic() > deadline:
                router.stop()
                raise SecureRunError(f"the router did not start (see logs/router.log; exit "
                                     f"{popen.poll()})")
            time.sleep(0.05)
        return router

    @property
    def pid(self) -> int:
        return self.popen.pid

    def stop(self, timeout: float = 5.0) -> dict[str, Any] | None:
        """SIGTERM, then SIGKILL; what its rules denied (None if it could not say)."""
        if self.popen.poll() is None:
            if process_state(self.popen.pid) == "T":      # a stopped router cannot act on SIGTERM
                os.kill(self.popen.pid, signal.SIGCONT)
            self.popen.terminate()
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(2.0)
        if not self.log.closed:
            self.log.close()
        try:
            return json.loads(self.denials_path.read_text())
        except (OSError, ValueError):
            return None


def local_identities(s: Scenario, dashboard: bool) -> list[str]:
    from protocol.wire import keys
    return [keys.ORCHESTRATOR, keys.WORLD, *s.robot_ids, host_identity(LOCAL_HOST)] + (
        [keys.DASHBOARD] if dashboard else [])
