"""Two parts of `fleet sim --threads 2` that could cost the threads their second core: the robots'
grid, which every thread builds itself once a step, and the size of the slices the threads take
in turn inside the many-steps kernel.

    python bench/thread_parts.py [--robots 10000] [--duration 10] [--rounds 4]
                                 [--slices 128,64,256,512]

Both on the generated grid formation of `bench/scale.py` and `bench/cores.py` (3 obstacles,
`simulate` with `record_every` 10), in this one process:

- the grid: `model.compiled.robot_grid` over the fleet's control points at the start, 400
  calls timed three times (us a call, the call from Python included);
- the slices: the 2-thread stepping with each `--slices` size of
  `engine.threads.SHARED_SLICE_ROBOTS` in turn, `--rounds` times (the machine's speed drifts:
  compare the sizes within one run), then each size's median.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from engine import threads  # noqa: E402
from engine.runner import simulate  # noqa: E402
from model import compiled  # noqa: E402
from model.law import LawParams  # noqa: E402
from protocol.scenario.generators import GeneratorSpec, generate  # noqa: E402
from protocol.scenario.parse import parse_scenario  # noqa: E402

GRID_CALLS = 400


def grid_us(scenario) -> list[float]:
    """us a `robot_grid` call over the fleet's starting control points, three times."""
    d, sigma = LawParams.from_scenario(scenario).d, scenario.robot_security_distance
    pose = np.array([r.pose for r in scenario.robots], dtype=float)
    alpha = np.empty((len(pose), 2))
    compiled.control_points(pose, d, alpha, 0, len(pose))
    compiled.robot_grid(alpha, sigma)
    times = []
    for _ in range(3):
        started = time.perf_counter()
        for _ in range(GRID_CALLS):
            compiled.robot_grid(alpha, sigma)
        times.append((time.perf_counter() - started) / GRID_CALLS * 1e6)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=10000)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--slices", default="128,64,256,512",
                        help="robots a slice, comma-separated (128: the default)")
    args = parser.parse_args()
    try:
        sizes = [int(x) for x in args.slices.split(",")]
    except ValueError:
        parser.error(f"--slices {args.slices!r}: comma-separated whole numbers")
    if not sizes or min(sizes) < 1 or args.robots < 2 or args.rounds < 1:
        parser.error("--slices sizes, --robots (2 or more) and --rounds must be positive")
    scenario = parse_scenario(generate(GeneratorSpec("grid", args.robots, obstacles=3,
                                                     duration=args.duration, seed=1)))
    print(f"robot_grid, {args.robots} robots: "
          + ", ".join(f"{t:.0f}" for t in grid_us(scenario)) + " us a call")
    simulate(scenario, record_every=10, threads=2)          # the kernels loaded
    stepping: dict[int, list[float]] = {size: [] for size in sizes}
    print(f"2-thread stepping, {args.robots} robots, {args.duration:g} s (s):")
    print("round " + "".join(f"{size:>9}" for size in sizes))
    for r in range(args.rounds):
        for size in sizes:
            threads.SHARED_SLICE_ROBOTS = size
            stepping[size].append(simulate(scenario, record_every=10, threads=2).wall_s)
        print(f"{r + 1:>5} " + "".join(f"{stepping[size][-1]:>9.3f}" for size in sizes),
              flush=True)
    print("median" + "".join(f"{statistics.median(stepping[size]):>9.3f}" for size in sizes))


if __name__ == "__main__":
    main()
