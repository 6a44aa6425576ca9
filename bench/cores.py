"""What this machine's second core gives the engine: the ceiling of `fleet sim --threads 2`.

    python bench/cores.py [--robots 10000] [--duration 10] [--rounds 3]

Three ways of stepping the same generated grid formation (as `bench/scale.py`'s, `simulate`
with `record_every` 10, every step's metrics included), each in a child process of its own,
taken in turn `--rounds` times (the machine's speed drifts: ratios are fair only within one
run):

- `alone`: one process, one thread (the many-steps kernel);
- `pair`: two such processes at once, each doing the whole fleet: the work of `alone` done
  twice, with nothing shared between them;
- `threads`: one process on 2 threads (`engine.threads`).

If the two cores were two whole cores for this work, `pair` would take as long as `alone`. A
virtual machine's two vCPUs may be two hardware threads of one core, or share its caches and
memory bandwidth with other guests: then `pair` takes longer, and `2 x alone / pair` is what two
threads of this kernel could at best reach on the machine (the threads' stepping can only
approach it: they also meet once a step and each builds the robots' grid). Each row
also gives the process's CPU time, so the threads' CPU beside `alone`'s is the cost of slicing
the step.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def child(robots: int, duration: float, threads: int) -> None:
    """Steps the fleet (after a warm-up that loads the kernels) and prints its times as JSON."""
    from engine.runner import simulate
    from protocol.scenario.generators import GeneratorSpec, generate
    from protocol.scenario.parse import parse_scenario

    spec = GeneratorSpec("grid", robots, obstacles=3, duration=duration, seed=1)
    scenario = parse_scenario(generate(spec))
    simulate(parse_scenario(generate(GeneratorSpec("grid", robots, obstacles=3, duration=0.1,
                                                   seed=1))), record_every=10, threads=threads)
    cpu, started = time.process_time(), time.perf_counter()
    trajectory = simulate(scenario, record_every=10, threads=threads)
    print(json.dumps({"stepping_s": trajectory.wall_s, "wall_s": time.perf_counter() - started,
                      "cpu_s": time.process_time() - cpu}))


def start(robots: int, duration: float, threads: int) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, __file__, "--child", str(threads), "--robots",
                             str(robots), "--duration", str(duration)], stdout=subprocess.PIPE,
                            text=True, cwd=ROOT)


def finish(process: subprocess.Popen[str]) -> dict[str, float]:
    out, _ = process.communicate(timeout=600)
    if process.returncode != 0:
        raise SystemExit(f"a child exited {process.returncode}")
    return json.loads(out.strip().splitlines()[-1])


def run(robots: int, duration: float, rounds: int) -> None:
    print(f"simulate, a {robots}-robot grid formation, {duration:g} s at dt 25 ms, record_every "
          f"10; stepping s (CPU s) per process")
    print(f"{'round':>5} {'alone':>14} {'pair, each':>22} {'2 threads':>14} {'ceiling':>8} "
          f"{'threads':>8} {'threads CPU / alone':>20}")
    ceilings, speed_ups = [], []
    for r in range(rounds):
        alone = finish(start(robots, duration, 1))
        pair = [finish(p) for p in [start(robots, duration, 1), start(robots, duration, 1)]]
        threaded = finish(start(robots, duration, 2))
        pair_s = statistics.mean(p["stepping_s"] for p in pair)
        ceiling = 2 * alone["stepping_s"] / pair_s
        speed_up = alone["stepping_s"] / threaded["stepping_s"]
        ceilings.append(ceiling)
        speed_ups.append(speed_up)
        pairs = ", ".join(f"{p['stepping_s']:.2f} ({p['cpu_s']:.2f})" for p in pair)
        print(f"{r + 1:>5} {alone['stepping_s']:>6.2f} ({alone['cpu_s']:>5.2f}) {pairs:>22} "
              f"{threaded['stepping_s']:>6.2f} ({threaded['cpu_s']:>5.2f}) {ceiling:>7.2f}x "
              f"{speed_up:>7.2f}x {threaded['cpu_s'] / alone['cpu_s']:>19.2f}x", flush=True)
    print(f"medians: ceiling (2 x alone / pair) {statistics.median(ceilings):.2f}x, "
          f"2 threads {statistics.median(speed_ups):.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=10_000)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.robots, args.duration, args.child)
    else:
        run(args.robots, args.duration, args.rounds)


if __name__ == "__main__":
    main()
