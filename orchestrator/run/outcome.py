"""What a fleet run is asked to do and how it ends: its options, its result, its errors."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from orchestrator.run.hold import HoldSwitch
from orchestrator.run.processes import Host, ProcessHandle
from protocol.session.transport import Transport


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
        from orchestrator.outputs.viewer import plain_url
        return plain_url(self.web_port, "127.0.0.1" if self.bind == "0.0.0.0" else self.bind)


@dataclass
class FleetResult:
    out: Path
    metrics: dict[str, Any]
    stats: dict[str, Any]
    startup_s: float
    run_s: float
    dashboard: ProcessHandle | None = None
    """Still serving the web viewer when the run used `DashboardOptions(web=True)`."""


def describe_failure(failure: BaseException) -> str:
    if isinstance(failure, KeyboardInterrupt):
        return f"interrupted by {failure}" if str(failure) else "interrupted"
    if isinstance(failure, OSError) and failure.filename:
        return f"{failure.filename}: {failure.strerror}"
    if isinstance(failure, FleetError):
        return str(failure)
    return f"{type(failure).__name__}: {failure}"


@dataclass(frozen=True)
class FleetOptions:
    """How to run a scenario as a fleet (`run_fleet`); the defaults are a lockstep run of
    local processes on loopback."""

    realtime: bool = False
    host: Host | None = None
    """This machine's processes (a `LocalHost` unless a test gives another)."""
    zenoh_config: Path | None = None
    start_timeout: float | None = None
    """How long the processes may take to be ready [s] (default: 30 s + 0.2 s per robot)."""
    show_progress: bool = True
    dashboard: DashboardOptions | None = None
    after_start: Callable[[Transport, str], None] | None = None
    """Called right after the start with the orchestrator's session and the run id (every
    process is connected to it): a hook for scripted interventions (forged traffic)."""
    before_start: Callable[[Transport, str], None] | None = None
    """Likewise once every process is ready, before the start."""
    extra_outputs: Callable[[Path, FleetResult], None] | None = None
    """Writes more of a completed run into its folder before the results are put in place
    (an OSError fails the run)."""
    hosts: dict[str, Host] | None = None
    """Remote hosts by name (`fleet host` daemons); the scenario's placement says what runs
    where."""
    listen: str | None = None
    """This machine's endpoint that remote hosts reach."""
    connect: tuple[str, ...] | list[str] = ()
    certs: Path | None = None
    """A secure run with the certificates of this folder (`fleet certs`)."""
    hold: HoldSwitch | None = None
    """Lockstep: held before a step from its start, and by SIGUSR1."""
    pace: float = 0.0
    """Lockstep: at most this many times real time (0: as fast as it can)."""
    bodies: str = "simulated"
    """Who moves the robots: the world's own unicycles, or `ros2` (robots over ROS 2)."""
    ros2_publish: bool = False
    """The world publishes the run's steps on ROS 2 as they are done."""
