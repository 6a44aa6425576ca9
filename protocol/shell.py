"""What every fleet process shell shares: signals and exit codes."""

from __future__ import annotations

import resource
import signal
from typing import Any

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_CONFIG_ERROR = 2
EXIT_INTERRUPTED = 130


def interrupt_on_signals() -> None:
    """SIGTERM and SIGINT raise KeyboardInterrupt in the main thread, so `with`/`finally`
    blocks close the Zenoh session (a process with a declared callback subscriber and an open
    session never exits, ZENOH-FACTS 5)."""
    def interrupt(signum: int, _frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)
    signal.signal(signal.SIGTERM, interrupt)
    signal.signal(signal.SIGINT, interrupt)


def process_usage() -> dict[str, Any]:
    """This process's CPU time [s] and peak resident memory [MB], for run statistics.

    The peak is VmHWM of the running program: getrusage's ru_maxrss also counts the parent's
    memory from before exec, which would charge every robot with the orchestrator's size."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    peak_mb = usage.ru_maxrss / 1024
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    peak_mb = int(line.split()[1]) / 1024
    except OSError:  # not Linux: fall back to getrusage
        pass
    return {"cpu_s": usage.ru_utime + usage.ru_stime, "max_rss_mb": peak_mb}


def percentile(sorted_values: list[float], q: float) -> float:
    """The q-th percentile of an ascending, non-empty list (linear interpolation, like numpy's
    default), without importing numpy into processes that do not otherwise need it."""
    position = (len(sorted_values) - 1) * q / 100.0
    low = int(position)
    high = min(low + 1, len(sorted_values) - 1)
    return sorted_values[low] + (sorted_values[high] - sorted_values[low]) * (position - low)


def add_process_args(parser: Any) -> None:
    """The flags every fleet process takes: scenario, run id, clock, start timeout, Zenoh."""
    from pathlib import Path

    from protocol.transport import add_transport_args
    parser.add_argument("--scenario", type=Path, required=True, help="scenario YAML file")
    parser.add_argument("--run", required=True, help="run id (the key-expression namespace)")
    parser.add_argument("--realtime", action="store_true", help="run at wall-clock period dt")
    parser.add_argument("--start-timeout", type=float, default=60.0, metavar="S",
                        help="give up if the run has not started after S seconds (default 60)")
    add_transport_args(parser)


def run_process(name: str, args: Any, body: Any, validate: Any = None) -> int:
    """The shell every fleet process shares: signals, the scenario (a bad one is one line and
    exit code 2), a Zenoh session from the command-line flags that is always closed, and exit
    code 130 on SIGINT/SIGTERM. `body(scenario, transport) -> exit code`; `validate(scenario)`
    may raise ScenarioError for checks of the process's own arguments."""
    import sys

    from protocol.scenario import ScenarioError
    from protocol.scenario_file import load_scenario
    from protocol.transport import Transport, config_from_args

    interrupt_on_signals()
    try:
        s = load_scenario(args.scenario)
        if validate is not None:
            validate(s)
    except ScenarioError as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        with Transport(config_from_args(args)) as transport:
            return body(s, transport)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
