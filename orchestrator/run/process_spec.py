"""What process to start, as a typed record: the one place a fleet process's command line is
built, for this machine (`LocalHost`) and for a `fleet host` daemon on another one.

A host never runs a command line or a path it was sent: it receives a `ProcessSpec` (checked
field by field), fills in what is its own (the endpoint it listens on, its scratch folder) and
builds the argv of this package's process itself. Fields that name local files (`scenario`,
`out`, `zenoh_config`, the TLS files) exist only on the orchestrator's machine and are never
sent; a process started by a remote host gets its scenario from the orchestrator over Zenoh
instead, and in a secure run its certificate and key from the host's own certificate folder
(private keys never travel).

In a secure run (`secure`) a process listens nowhere: `connect` is its router's endpoint and
the TLS files are its identity's.
"""

from __future__ import annotations

import math
import re
import sys
from dataclasses import asdict, dataclass, fields
from typing import Any

from protocol.wire.keys import RUN_ID_PATTERN

SPEC_VERSION = 3
"""2: `pace`; 3: `bodies`, `ros2_publish`."""
ROLES = {"world": "world", "agent": "agent", "dashboard": "orchestrator.outputs.dashboard"}
"""Role -> the module `python -m` runs."""
NAME_PATTERN = re.compile(r"[a-z0-9_-]{1,32}")
ENDPOINT_PATTERN = re.compile(
    r"(tcp|tls)/(\d{1,3}(\.\d{1,3}){3}|localhost|[a-zA-Z0-9.-]{1,253}):\d{1,5}")
_MAX_ENDPOINTS = 4096
LOCAL_ONLY = ("scenario", "out", "zenoh_config", "tls_ca", "tls_cert", "tls_key")


class SpecError(ValueError):
    """A process spec that cannot be started; the message names the field."""


@dataclass(frozen=True)
class ProcessSpec:
    run: str
    name: str
    """`world`, `dashboard` or a robot id."""
    role: str
    """`world`, `agent` or `dashboard`."""
    connect: tuple[str, ...]
    rejoin_connect: tuple[str, ...] = ()
    listen: str = ""
    """Filled in by the host that starts it: an endpoint of that host."""
    realtime: bool = False
    pace: float = 0.0
    """The world in lockstep: at most this many times real time (0: as fast as it can)."""
    bodies: str = "simulated"
    """The world's bodies: `simulated` or `ros2` (`world.bodies`)."""
    ros2_publish: bool = False
    """The world publishes its steps on ROS 2 (`ros2.live_view`)."""
    join: bool = False
    start_timeout: float = 60.0
    frames: bool = False
    clock_offset_s: float = 0.0
    """The host clock minus the orchestrator's [s], as the orchestrator measured it."""
    web: bool = False
    native: bool = False
    web_port: int = 9090
    grpc_port: int = 9876
    bind: str = "127.0.0.1"
    scenario: str | None = None
    """A scenario file on this machine (local runs); None: ask the orchestrator over Zenoh."""
    out: str | None = None
    """The world's results folder (a remote host uses its own scratch folder)."""
    zenoh_config: str | None = None
    secure: bool = False
    """A client of its router over mutual TLS (with `tls_*`), listening nowhere."""
    tls_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    """The TLS files of this process's identity on the machine that starts it."""

    def to_wire(self) -> dict[str, Any]:
        body = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()
                if k not in LOCAL_ONLY}
        return {"version": SPEC_VERSION, **body}

    @classmethod
    def from_wire(cls, body: Any) -> "ProcessSpec":
        """Check every field of a received spec; SpecError names the first bad one."""
        if not isinstance(body, dict) or body.get("version") != SPEC_VERSION:
            raise SpecError(f"version: expected {SPEC_VERSION}")
        wanted = {f.name for f in fields(cls)} - set(LOCAL_ONLY)
        got = set(body) - {"version"}
        if got != wanted:
            raise SpecError(f"fields: missing {sorted(wanted - got)}, "
                            f"unexpected {sorted(map(str, got - wanted))}")
        values = {k: body[k] for k in wanted}
        for name in ("connect", "rejoin_connect"):
            if not isinstance(values[name], list):
                raise SpecError(f"{name}: expected a list")
            values[name] = tuple(values[name])
        spec = cls(**values)
        spec.check()
        return spec

    def check(self) -> None:
        def need(ok: bool, field: str, what: str) -> None:
            if not ok:
                raise SpecError(f"{field}: {what}")
        need(isinstance(self.run, str) and bool(RUN_ID_PATTERN.fullmatch(self.run)), "run",
             "not a run id")
        need(isinstance(self.name, str) and bool(NAME_PATTERN.fullmatch(self.name)), "name",
             "not a process name")
        need(self.role in ROLES, "role", f"one of {', '.join(ROLES)}")
        need(self.role != "world" or self.name == "world", "name", "the world is `world`")
        need(self.role != "dashboard" or self.name == "dashboard", "name",
             "the dashboard is `dashboard`")
        for field in ("connect", "rejoin_connect"):
            value = getattr(self, field)
            need(isinstance(value, tuple) and len(value) <= _MAX_ENDPOINTS and all(
                isinstance(e, str) and ENDPOINT_PATTERN.fullmatch(e) for e in value), field,
                "a list of tcp/HOST:PORT endpoints")
        need(self.listen == "" or (isinstance(self.listen, str)
                                   and bool(ENDPOINT_PATTERN.fullmatch(self.listen))),
             "listen", "a tcp/HOST:PORT endpoint")
        if self.secure:
            need(self.listen == "", "listen", "none in a secure run (a client of its router)")
            need(all(e.startswith("tls/") for e in (*self.connect, *self.rejoin_connect)),
                 "connect", "tls/ endpoints only in a secure run")
        for field in ("realtime", "join", "frames", "web", "native", "secure", "ros2_publish"):
            need(isinstance(getattr(self, field), bool), field, "a bool")
        for field in ("start_timeout", "clock_offset_s", "pace"):
            value = getattr(self, field)
            need(isinstance(value, (int, float)) and not isinstance(value, bool)
                 and math.isfinite(value), field, "a finite number")
        need(0 < self.start_timeout <= 3600, "start_timeout", "in (0, 3600] s")
        need(self.bodies in ("simulated", "ros2"), "bodies", "simulated or ros2")
        need(self.pace == 0 or 0.001 <= self.pace <= 1000, "pace",
             "0 (as fast as it can) or in [0.001, 1000]")
        for field in ("web_port", "grpc_port"):
            value = getattr(self, field)
            need(isinstance(value, int) and not isinstance(value, bool) and 0 < value < 65536,
                 field, "a port")
        need(isinstance(self.bind, str) and bool(re.fullmatch(r"[0-9a-fA-F.:]{2,45}", self.bind)),
             "bind", "an IP address")


def command_line(spec: ProcessSpec, python: str = sys.executable) -> list[str]:
    """The argv of the process a spec describes (no shell is ever involved)."""
    return [python, "-m", ROLES[spec.role], *process_args(spec)]


def process_args(spec: ProcessSpec) -> list[str]:
    """The arguments after `python -m <module>` (`command_line`), of a checked spec."""
    spec.check()
    if not spec.listen and not spec.secure:
        raise SpecError("listen: no endpoint was given to the process")
    if spec.secure and not (spec.tls_ca and spec.tls_cert and spec.tls_key):
        raise SpecError("tls: a secure process needs its CA, certificate and key files")
    argv = ["--run", spec.run, "--start-timeout", repr(float(spec.start_timeout))]
    argv += ["--scenario", spec.scenario] if spec.scenario else ["--params-from-run"]
    if spec.role == "agent":
        argv += ["--id", spec.name]
        if spec.join:
            argv.append("--join")
        for endpoint in spec.rejoin_connect:
            argv += ["--rejoin-connect", endpoint]
    if spec.role in ("agent", "world"):
        if spec.realtime:
            argv.append("--realtime")
        if spec.clock_offset_s:
            # `=`: a negative offset must not read as an option
            argv.append(f"--clock-offset={float(spec.clock_offset_s)!r}")
    if spec.role == "world":
        if spec.out is None:
            raise SpecError("out: the world needs a results folder")
        argv += ["--out", spec.out]
        if spec.frames:
            argv.append("--frames")
        if spec.pace:
            argv += ["--pace", repr(float(spec.pace))]
        if spec.bodies != "simulated":
            argv += ["--bodies", spec.bodies]
        if spec.ros2_publish:
            argv.append("--ros2-publish")
    if spec.role == "dashboard":
        argv += ["--web-port", str(spec.web_port), "--grpc-port", str(spec.grpc_port),
                 "--bind", spec.bind] + (["--web"] if spec.web else []) + (
                     ["--native"] if spec.native else [])
        if spec.out is not None:
            argv += ["--log-dir", spec.out]
    if spec.zenoh_config is not None:
        argv += ["--zenoh-config", spec.zenoh_config]
    if spec.secure:
        argv += ["--tls-ca", str(spec.tls_ca), "--tls-cert", str(spec.tls_cert),
                 "--tls-key", str(spec.tls_key)]
    else:
        argv += ["--listen", spec.listen]
    for endpoint in spec.connect:
        argv += ["--connect", endpoint]
    return argv
