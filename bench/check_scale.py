"""How long checking a scenario takes as the fleet grows.

    python bench/check_scale.py [--robots 1000 10000 100000]

For each size it builds a ring scenario (robots 1 m apart on a circle, each linked to the next)
and prints the time `parse_scenario` takes on the mapping, and the time `fleet check` takes on
the same scenario written as YAML (reading, decoding and parsing the file as well).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))

from protocol.scenario.parse import parse_scenario  # noqa: E402
from protocol.scenario.loading import load_scenario  # noqa: E402


def ring_scenario(n: int, spacing_m: float = 1.0) -> dict[str, Any]:
    """A ring of `n` robots `spacing_m` apart, heading along the ring, the formation the ring."""
    radius = max(n * spacing_m / (2 * math.pi), 1.0)
    robots = []
    for i in range(n):
        a = 2 * math.pi * i / n
        x, y = radius * math.cos(a), radius * math.sin(a)
        robots.append({"id": f"r{i}", "pose": [x, y, a + math.pi / 2], "z": [x, y]})
    return {
        "name": f"ring-{n}",
        "robots": robots,
        "leader": "r0",
        "graph": {"edges": [[f"r{i}", f"r{(i + 1) % n}"] for i in range(n if n > 2 else n - 1)]},
        "gains": {"gamma": 1.0, "lambda": 0.8, "k": 0.1},
        "control_point_distance": 0.1,
        "dt": 0.05,
        "duration": 1.0,
        "transition_time": 0.8,
        "reference": {"kind": "constant", "point": [0.0, 0.0]},
    }


def run(robots: tuple[int, ...] = (1000, 10000, 100000)) -> list[tuple[int, float, float]]:
    """(robots, parse seconds, check seconds) for each size; CPU seconds are printed as well,
    since a shared machine stretches wall time."""
    rows = []
    for n in robots:
        data = ring_scenario(n)
        started, cpu = time.perf_counter(), time.process_time()
        parse_scenario(data)
        parse_s, parse_cpu = time.perf_counter() - started, time.process_time() - cpu
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "ring.yaml"
            path.write_text(yaml.safe_dump(data, default_flow_style=None))
            started, cpu = time.perf_counter(), time.process_time()
            load_scenario(path)
            check_s, check_cpu = time.perf_counter() - started, time.process_time() - cpu
        rows.append((n, parse_s, check_s))
        print(f"{n:>8} robots  parse {parse_s:8.3f} s (CPU {parse_cpu:7.3f} s)  check (YAML file) "
              f"{check_s:8.3f} s (CPU {check_cpu:7.3f} s)", flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[1000, 10000, 100000])
    run(tuple(parser.parse_args().robots))
    return 0


if __name__ == "__main__":
    sys.exit(main())
