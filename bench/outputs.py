"""How long `fleet sim` takes with and without its outputs (recording, figures), warm.

    python bench/outputs.py [--config CONFIG] [--repeat 3] [--root DIR]

Runs the whole command as a user would (a fresh interpreter each time, numba's cache already
filled by a first run that is not counted) with outputs, with `--no-recording`, with
`--no-figures` and with neither, and prints the best wall time of each; then the phases inside
one process (imports, simulation, metrics, run folder, recording, figures). `--root` runs
another checkout the same way (e.g. main, for a before/after comparison); `--concurrent` times
a sketch that draws the figures in a forked child while the recording is written.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

VARIANTS = {"with outputs": [], "--no-figures": ["--no-figures"],
            "--no-recording": ["--no-recording"],
            "neither": ["--no-recording", "--no-figures"]}

PHASES = """
import time, sys
marks = [(time.perf_counter(), time.process_time())]
def mark():
    marks.append((time.perf_counter(), time.process_time()))
from protocol.scenario.loading import load_scenario
from engine.runner import simulate
from engine.metrics import compute_metrics
from orchestrator.outputs.results import write_run
mark()
s = load_scenario(sys.argv[1])
tr = simulate(s)
mark()
arrays = tr.arrays()
m = compute_metrics(s, arrays, tr.wall_s)
mark()
write_run(sys.argv[2], s, arrays, m)
mark()
from orchestrator.outputs.results import write_recording_file
write_recording_file(sys.argv[2] + "/recording.rrd", s, arrays, "bench")
mark()
from orchestrator.outputs.figures import write_figures
write_figures(s, arrays, sys.argv[2] + "/figures")
mark()
names = ("imports", "simulate (load kernels + step)", "metrics", "trajectory.npz, metrics.json",
         "recording (import rerun + write)", "figures (import matplotlib + draw)")
for name, (a, b) in zip(names, zip(marks, marks[1:])):
    print(f"  {name:<36}{b[0] - a[0]:6.3f} s wall {b[1] - a[1]:6.3f} s CPU")
"""


CONCURRENT = """
import os, sys, time
started = time.perf_counter()
from protocol.scenario.loading import load_scenario
from engine.runner import simulate
from engine.metrics import compute_metrics
from orchestrator.outputs.results import write_run
s = load_scenario(sys.argv[1])
tr = simulate(s)
arrays = tr.arrays()
child = os.fork()          # before rerun or matplotlib start any thread
if child == 0:
    from orchestrator.outputs.figures import write_figures
    write_figures(s, arrays, sys.argv[2] + "/figures")
    os._exit(0)
m = compute_metrics(s, arrays, tr.wall_s)
write_run(sys.argv[2], s, arrays, m)
from orchestrator.outputs.results import write_recording_file
write_recording_file(sys.argv[2] + "/recording.rrd", s, arrays, "bench")
_, status = os.waitpid(child, 0)
assert status == 0
print(f"  whole run, figures in a forked child  {time.perf_counter() - started:6.3f} s wall"
      " (after interpreter start)")
"""
"""What `fleet sim` could take if it drew the figures in a child forked after the simulation,
while it writes the run folder and the recording (needs orchestrator/outputs/results.py and cli.py)."""


def _env(root: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(root)}


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def time_command(root: Path, config: Path, extra: list[str], repeat: int
                 ) -> tuple[float, float]:
    """Best wall time and best CPU time (user + system) [s] of `fleet sim CONFIG EXTRA` over
    `repeat` runs. On a shared machine the CPU time is the steadier figure."""
    best, best_cpu = float("inf"), float("inf")
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            cpu = _children_cpu_s()
            started = time.perf_counter()
            subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim", str(config),
                            "--out", str(Path(tmp) / "run"), "--quiet", *extra], cwd=root,
                           env=_env(root), check=True, stdout=subprocess.DEVNULL)
            best = min(best, time.perf_counter() - started)
            best_cpu = min(best_cpu, _children_cpu_s() - cpu)
    return best, best_cpu


def run(config: Path = ROOT / "configs" / "paper-10-agents.yaml", repeat: int = 3,
        root: Path = ROOT, concurrent: bool = False) -> dict[str, tuple[float, float]]:
    """Best (wall, CPU) times [s] per variant; prints them and the phases of one run."""
    config = config.resolve()
    time_command(root, config, VARIANTS["neither"], 1)      # fill numba's cache if needed
    print(f"fleet sim {config.name} ({root}), best of {repeat}, warm; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores:")
    times = {}
    for name, extra in VARIANTS.items():
        times[name] = time_command(root, config, extra, repeat)
        print(f"  {name:<16}{times[name][0]:6.2f} s wall {times[name][1]:6.2f} s CPU",
              flush=True)
    print("phases, in one process:")
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-c", PHASES, str(config), tmp], cwd=root,
                       env=_env(root), check=True)
    if concurrent:
        print("outputs written concurrently (a sketch, not what fleet sim does):")
        for _ in range(repeat):
            with tempfile.TemporaryDirectory() as tmp:
                subprocess.run([sys.executable, "-c", CONCURRENT, str(config), tmp], cwd=root,
                               env=_env(root), check=True)
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=ROOT / "configs" / "paper-10-agents.yaml")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--root", type=Path, default=ROOT,
                        help="the checkout to run (default: this one)")
    parser.add_argument("--concurrent", action="store_true",
                        help="also time a sketch that draws the figures in a forked child while "
                             "the recording is written")
    args = parser.parse_args()
    run(args.config, args.repeat, args.root.resolve(), args.concurrent)
    return 0


if __name__ == "__main__":
    sys.exit(main())
