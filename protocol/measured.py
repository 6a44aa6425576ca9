"""Run a command and measure its peak resident memory, whatever the size of the caller.

`wait4`'s `ru_maxrss` of a child is the largest of the child and its descendants, but Linux
also carries over into it the high-water mark of the memory the child had before its `exec`:
a child that Python starts by `vfork` counts the whole caller's peak. A 10-robot run started
from a pytest process that had grown to 650 MB "peaked" at 650 MB. So the command is started
from a small launcher (this module run as a program), whose own memory is what it carries over:
about 10 MB.

    measured = run_measured([sys.executable, "-m", "orchestrator.cli", "sim", "x.yaml"])
    measured.peak_bytes, measured.returncode, measured.stderr
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence


@dataclass(frozen=True)
class Measured:
    returncode: int
    peak_bytes: int
    """The largest resident set of the command and of any process it waited for."""
    wall_s: float
    stderr: str


def run_measured(command: Sequence[str], cwd: str | Path | None = None,
                 env: Mapping[str, str] | None = None, timeout: float | None = None) -> Measured:
    """Run `command` (its stdout discarded) through the launcher and return what it measured."""
    launcher = [sys.executable, "-m", "protocol.measured", "--", *command]
    here = str(Path(__file__).resolve().parents[1])      # so the launcher finds this module
    environment = dict(os.environ if env is None else env)
    environment["PYTHONPATH"] = os.pathsep.join(
        part for part in (here, environment.get("PYTHONPATH", "")) if part)
    done = subprocess.run(launcher, cwd=cwd, env=environment, capture_output=True, text=True,
                          timeout=timeout)
    if done.returncode != 0 or not done.stdout.strip():
        raise RuntimeError(f"the measuring launcher failed (exit {done.returncode}): "
                           f"{done.stderr.strip()[-2000:]}")
    report = json.loads(done.stdout.strip().splitlines()[-1])
    return Measured(report["returncode"], report["peak_bytes"], report["wall_s"], done.stderr)


def main(argv: Sequence[str]) -> int:
    """The launcher: `python -m protocol.measured -- COMMAND...` prints one line of JSON."""
    if not argv or argv[0] != "--" or len(argv) < 2:
        print("usage: python -m protocol.measured -- COMMAND [ARG...]", file=sys.stderr)
        return 2
    started = time.perf_counter()
    child = subprocess.Popen(list(argv[1:]), stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(child.pid, 0)
    report = {"returncode": os.waitstatus_to_exitcode(status),
              "peak_bytes": usage.ru_maxrss * 1024,          # kilobytes on Linux
              "wall_s": time.perf_counter() - started}
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
