"""What every fleet process shell shares: signals, exit codes, the run key, the parent watch,
a log that cannot kill the process, and its run statistics (CPU time, peak memory from /proc,
percentiles).

The shell sits on top of protocol/ (it loads the scenario and opens the Zenoh session), but it
imports those inside the functions that need them: a process calls `leave_when_orphaned` first
thing, before Zenoh, YAML and msgpack are loaded, so importing this module must stay cheap. The
arrows still point down (the layering test counts these imports too)."""

from __future__ import annotations

import contextlib
import os
import resource
import signal
import stat
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any, TextIO

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_CONFIG_ERROR = 2
EXIT_INTERRUPTED = 130


def interrupt_on_signals() -> None:
    """SIGTERM and SIGINT raise KeyboardInterrupt in the main thread, so `with`/`finally`
    blocks close the Zenoh session (a process with a declared callback subscriber and an open
    session never exits: the subscriber's thread is not a daemon, and `atexit` does not help)."""
    def interrupt(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)
    signal.signal(signal.SIGTERM, interrupt)
    signal.signal(signal.SIGINT, interrupt)


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """SIGTERM and SIGINT inside the block are held until it ends (then KeyboardInterrupt), so a
    result being saved is not cut short by the stop that follows it."""
    held: list[int] = []

    def hold(signum: int, _frame: object) -> None:
        held.append(signum)
    previous = {sig: signal.signal(sig, hold) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if held:
        raise KeyboardInterrupt(signal.Signals(held[0]).name)


class SafeStream:
    """A text stream whose write errors are counted, not raised: a process whose log is on a
    full (or vanished) disk goes on, and whoever really cannot write its result reports it."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.failed_writes = 0

    def write(self, text: str) -> int:
        try:
            return self.stream.write(text)
        except (OSError, ValueError):     # ENOSPC, EIO, EPIPE; ValueError: closed
            self.failed_writes += 1
            return len(text)

    def flush(self) -> None:
        try:
            self.stream.flush()
        except (OSError, ValueError):
            self.failed_writes += 1

    def __getattr__(self, name: str) -> Any:
        return getattr(self.stream, name)


def protect_output() -> None:
    """Wrap sys.stdout and sys.stderr in SafeStream (once)."""
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if stream is not None and not isinstance(stream, SafeStream):
            setattr(sys, name, SafeStream(stream))


def failed_log_writes() -> int:
    """Writes to stdout and stderr that failed since protect_output."""
    return sum(s.failed_writes for s in (sys.stdout, sys.stderr) if isinstance(s, SafeStream))


def cpu_s() -> float:
    """This process's CPU time so far, every thread, user and system [s]."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def process_usage() -> dict[str, Any]:
    """This process's CPU time [s] and peak resident memory [MB], for run statistics.

    The peak is VmHWM of the running program: getrusage's ru_maxrss also counts the parent's
    memory from before exec, which would charge every robot with the orchestrator's size."""
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    peak_mb = int(line.split()[1]) / 1024
    except OSError:  # not Linux: fall back to getrusage
        pass
    return {"cpu_s": cpu_s(), "max_rss_mb": peak_mb}


def process_state(pid: int) -> str | None:
    """The kernel's one-letter state of a local process (R, S, T: stopped, Z, ...), or None
    when there is none (or no /proc)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return None


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform has one). A
    cgroup's CPU quota is not seen."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)


def machine_cpu_times(path: str = "/proc/stat") -> tuple[int, int] | None:
    """(busy, total) clock ticks of every core of this machine since boot (Linux), None where
    they cannot be read. Idle and I/O wait are not busy; time the hypervisor took (steal) is,
    since the machine's processes could not have it."""
    try:
        with open(path) as f:
            fields = [int(x) for x in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    if len(fields) < 5:
        return None
    total = sum(fields)
    return total - fields[3] - fields[4], total


def busy_fraction(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of the machine's cores that were busy between two `machine_cpu_times`."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])


def percentile(sorted_values: list[float], q: float) -> float:
    """The q-th percentile of an ascending, non-empty list (linear interpolation, like numpy's
    default), without importing numpy into processes that do not otherwise need it."""
    position = (len(sorted_values) - 1) * q / 100.0
    low = int(position)
    high = min(low + 1, len(sorted_values) - 1)
    return sorted_values[low] + (sorted_values[high] - sorted_values[low]) * (position - low)


def percentiles_ms(seconds: list[float]) -> dict[str, float]:
    """p50, p90, p99 and p100 of durations in seconds, in milliseconds ({} for none)."""
    if not seconds:
        return {}
    values = sorted(v * 1e3 for v in seconds)
    return {f"p{q}": percentile(values, q) for q in (50, 90, 99, 100)}


def add_process_args(parser: Any) -> None:
    """The flags every fleet process takes: scenario, run id, clock, start timeout, Zenoh."""
    from pathlib import Path

    from protocol.session.transport import add_transport_args
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--scenario", type=Path, help="scenario YAML file")
    source.add_argument("--params-from-run", action="store_true",
                        help="ask the run's orchestrator for this process's part of the "
                             "scenario over Zenoh (a process a `fleet host` starts)")
    parser.add_argument("--clock-offset", type=float, default=0.0, metavar="S",
                        help="this machine's clock minus the orchestrator's [s]; message times "
                             "are given on the orchestrator's clock")
    parser.add_argument("--run", required=True, help="run id (the key-expression namespace)")
    parser.add_argument("--realtime", action="store_true", help="run at wall-clock period dt")
    parser.add_argument("--start-timeout", type=float, default=60.0, metavar="S",
                        help="give up if the run has not started after S seconds (default 60)")
    parser.add_argument("--key-file", type=Path, default=None, metavar="FILE",
                        help="read the run's key (64 hex digits) from FILE, which only its "
                             "owner may read (mode 0600); default: the first line of standard "
                             "input, which is how `fleet run` hands it over")
    add_transport_args(parser)


class RunKeyError(ValueError):
    """The run key could not be read; the message says why."""


def read_run_key(key_file: Any = None) -> bytes:
    """The run key: 64 hex digits on the first line of `key_file` (owner-only permissions) or,
    without one, of standard input. Never on a command line (others can read /proc/*/cmdline)."""
    from protocol.wire.messages import KEY_BYTES
    if key_file is not None:
        try:
            mode = os.stat(key_file).st_mode
            if mode & (stat.S_IRWXG | stat.S_IRWXO):
                raise RunKeyError(f"--key-file {key_file}: others may read it (mode "
                                f"{stat.S_IMODE(mode):04o}); chmod 600 it")
            with open(key_file, "rb") as f:
                line = f.readline(256)
        except OSError as err:
            raise RunKeyError(f"--key-file {key_file}: {err.strerror}") from None
        source = f"--key-file {key_file}"
    else:
        line = sys.stdin.buffer.readline(256) if sys.stdin is not None else b""
        source = "standard input"
    try:
        key = bytes.fromhex(line.decode("ascii").strip())
    except (UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != KEY_BYTES:
        raise RunKeyError(f"no run key on {source} (expected {2 * KEY_BYTES} hex digits on the "
                        "first line; `fleet run` hands it over)")
    return key


PARENT_POLL_S = 0.25
CLOSE_DEADLINE_S = 1.5
"""How long a fleet process's Zenoh session may take to close (`Transport.close`)."""
ORCHESTRATOR_GRACE_S = 10.0
"""A fleet process that has not seen the orchestrator's liveliness token this long after its
session opened leaves (the orchestrator died before it could connect); once seen, it leaves as
soon as the token goes."""


ORPHAN_EXIT_S = 3.0
"""An orphan that has not ended this long after its own SIGTERM ends at once."""


def leave_when_orphaned() -> None:
    """Interrupt this process (as SIGTERM would) once its parent, the orchestrator or the host
    that started it, is gone: a fleet process never outlives whoever launched it, even when
    that one was SIGKILLed before the process could see it over Zenoh. Call it first thing,
    before the heavy imports: until the shell installs its handlers a SIGTERM simply ends the
    process, which is right while it holds nothing. The parent says who it is in
    FLEET_PARENT_PID (it may die before the child looks); without it, the parent at the call."""
    parent = int(os.environ.get("FLEET_PARENT_PID", "0") or 0) or os.getppid()
    if parent == 1:             # started by init (a service manager): nobody to outlive
        return

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        print("the process that started this one is gone; leaving", file=sys.stderr,
              flush=True)
        os.kill(os.getpid(), signal.SIGTERM)
        # the orderly stop saves what it has and closes Zenoh within its deadline; should it
        # still hang (seen once in a loaded test run), nobody is left to end this process
        time.sleep(ORPHAN_EXIT_S)
        os._exit(130)
    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def run_process(name: str, args: Any, body: Any, validate: Any = None,
                config: Any = None, direct: bool = False) -> int:
    """The shell every fleet process shares: signals, the scenario (a bad one is one line and
    exit code 2), a Zenoh session from the command-line flags that is always closed, and exit
    code 130 on SIGINT/SIGTERM. `body(scenario, transport) -> exit code`; `validate(scenario)`
    may raise ScenarioError for checks of the process's own arguments; `config` replaces the
    Zenoh config made from the flags; `direct`: a session whose callbacks run in Zenoh's
    network thread (`Transport`), on Zenoh's runtime with one thread (`use_runtime_for`). A log
    that cannot be written (a full disk) does not stop the process (SafeStream)."""
    from protocol.scenario.errors import ScenarioError
    from protocol.scenario.loading import load_scenario
    from protocol.session.transport import Transport, config_from_args, use_runtime_for

    protect_output()
    interrupt_on_signals()
    try:
        key = read_run_key(args.key_file)
    except RunKeyError as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    if args.scenario is not None:      # a file on this machine: checked before connecting
        try:
            s = load_scenario(args.scenario)
            if validate is not None:
                validate(s)
        except ScenarioError as err:
            print(f"{name}: error: {err}", file=sys.stderr)
            return EXIT_CONFIG_ERROR
    from protocol.session.tls_files import TlsFilesError
    from protocol.session.transport import tls_from_args
    try:
        tls = tls_from_args(args)     # before anything connects; names the file that is wrong
        config = config or config_from_args(args)
    except (TlsFilesError, ValueError) as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    use_runtime_for(direct)
    try:
        with Transport(config, key, clock_offset_s=getattr(args, "clock_offset", 0.0),
                       exact_keys=tls is not None, direct=direct) as transport:
            transport.close_deadline_s = CLOSE_DEADLINE_S
            if args.scenario is None:
                from protocol.session.params import ParamsError, fetch_params
                try:
                    s = fetch_params(transport, args.run, name, args.start_timeout)
                    if validate is not None:
                        validate(s)
                except (ParamsError, ScenarioError) as err:
                    print(f"{name}: error: {err}", file=sys.stderr)
                    return EXIT_CONFIG_ERROR
            return body(s, transport)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
