"""The orchestrator's side of a `fleet host` daemon: a `Host` whose processes run on another
machine, driven by Zenoh queries (`orchestrator.hosts.daemon` lists the requests).

`RemoteHost` and `LocalHost` are interchangeable for `FleetRun` and its nemesis: reserve
endpoints, spawn from a typed spec, signal, read a process's state; and, for a remote one, fetch
the files its processes left on that machine and measure its clock against ours."""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import msgspec

from orchestrator.hosts.requests import OPS, RPC_VERSION
from orchestrator.run.process_spec import ProcessSpec
from protocol.names import HOST_NAME_PATTERN
from protocol.wire import keys

SIGNAL_NAMES = {signal.SIGKILL: "kill", signal.SIGSTOP: "stop", signal.SIGCONT: "cont",
                signal.SIGTERM: "term"}
STATE_CACHE_S = 0.2
"""How long a process's state read from its host is reused (poll() is called in loops)."""


class HostError(Exception):
    """A host refused a request, or did not answer; the message names the host."""


@dataclass(frozen=True)
class ClockOffset:
    offset_s: float
    """The host's wall clock minus ours [s]."""
    rtt_s: float
    """Round trip of the sample the offset comes from [s]; the offset is within +- rtt/2."""
    samples: int


class RemoteHost:
    remote = True

    def __init__(self, name: str) -> None:
        if not HOST_NAME_PATTERN.fullmatch(name):
            raise ValueError(f"host name {name!r} must match [a-z0-9_-]{{1,64}}")
        self.name = name
        self.transport: Any = None
        self.lost = False
        """Its liveliness token went: everything on it is gone."""
        self.address: str | None = None

    def attach(self, transport: Any) -> None:
        """Talk to the daemon over this session (the orchestrator's)."""
        self.transport = transport

    def call(self, op: str, timeout: float = 5.0, **fields: Any) -> dict[str, Any]:
        if self.transport is None:
            raise HostError(f"host {self.name}: not attached to a session")
        if self.lost:
            raise HostError(f"host {self.name} is gone")
        # the daemon's own request type (`orchestrator.hosts.requests`): an unknown op or a
        # misnamed field fails here, before anything is sent
        payload = msgspec.msgpack.encode(OPS[op](version=RPC_VERSION, **fields))
        # named: the daemon counts reservations per asking session (`orchestrator.hosts.limits`)
        replies = self.transport.query(keys.host_rpc(self.name), payload, timeout=timeout,
                                       named=True)
        if not replies:
            raise HostError(f"host {self.name} did not answer {op!r} in {timeout:g} s")
        reply = msgpack.unpackb(replies[0], raw=False)
        if not isinstance(reply, dict) or not reply.get("ok"):
            error = reply.get("error") if isinstance(reply, dict) else "a malformed reply"
            raise HostError(f"host {self.name} refused {op!r}: {error}")
        return reply

    def hello(self, timeout: float = 5.0) -> dict[str, Any]:
        reply = self.call("hello", timeout)
        self.address = reply.get("address")
        return reply

    def clock_offset(self, rounds: int = 8) -> ClockOffset:
        """NTP-style: t0 sent, t1 arrived there, t2 answered there, t3 back here; offset =
        ((t1 - t0) + (t2 - t3)) / 2, taken from the round with the shortest round trip."""
        best: tuple[float, float] | None = None
        for _ in range(rounds):
            t0 = time.time()
            reply = self.call("time")
            t3 = time.time()
            rtt = (t3 - t0) - (reply["t2"] - reply["t1"])
            offset = ((reply["t1"] - t0) + (reply["t2"] - t3)) / 2
            if best is None or rtt < best[1]:
                best = (offset, rtt)
        assert best is not None
        return ClockOffset(best[0], best[1], rounds)

    def reserve(self, run: str, names: list[str]) -> dict[str, str]:
        return dict(self.call("reserve", run=run, names=names)["endpoints"])

    def spawn(self, spec: ProcessSpec, log_path: Path, key: bytes) -> "RemoteProcess":
        reply = self.call("spawn", run=spec.run, spec=spec.to_wire(), key=key)
        return RemoteProcess(spec.name, int(reply["pid"]), self, spec.run, spec.join)

    def fetch(self, run: str, name: str, what: str) -> bytes | None:
        return self.call("fetch", timeout=60.0, run=run, name=name, what=what)["data"]

    def teardown(self, run: str) -> None:
        self.call("teardown", timeout=15.0, run=run)


class RemoteProcess:
    """A process on a remote host, as `FleetRun` sees its local ones."""

    def __init__(self, name: str, pid: int, host: RemoteHost, run: str, restart: bool) -> None:
        self.name = name
        self.pid = pid
        self.host = host
        self.run = run
        self.restart = restart
        self._exit: int | None = None
        self._state: str | None = "R"
        self._read_at = 0.0

    def _refresh(self, force: bool = False) -> None:
        if self._exit is not None:
            return
        if self.host.lost:
            self._exit, self._state = -signal.SIGKILL, None
            return
        if not force and time.monotonic() - self._read_at < STATE_CACHE_S:
            return
        try:
            reply = self.host.call("state", timeout=2.0, run=self.run, name=self.name)
        except Exception:       # the host went, or did not answer in time: read again later
            return
        self._read_at = time.monotonic()
        if reply.get("pid") == self.pid:
            self._exit, self._state = reply.get("exit"), reply.get("state")

    def poll(self) -> int | None:
        self._refresh()
        return self._exit

    def state(self) -> str | None:
        self._refresh(force=True)
        return self._state

    def send_signal(self, sig: int) -> None:
        if self.poll() is not None or sig not in SIGNAL_NAMES:
            return
        try:
            reply = self.host.call("signal", run=self.run, name=self.name,
                                   signal=SIGNAL_NAMES[sig])
        except HostError:
            return
        self._exit, self._state = reply.get("exit"), reply.get("state")
        self._read_at = time.monotonic()

    def wait(self, timeout: float) -> int | None:
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            self._refresh(force=True)
            if self._exit is not None or time.monotonic() >= deadline:
                return self._exit
            time.sleep(0.05)
