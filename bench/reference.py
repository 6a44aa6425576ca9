"""Throughput of the in-process reference run (`fleet sim`).

Prints steps per second and the real-time factor for the paper's 4- and 10-agent cases and for a
generated 100-robot grid formation, best of `repeats` runs (the first run of a fresh checkout
also pays numba's compile; that is reported separately).

    python bench/reference.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocol.scenario.loading import load_scenario  # noqa: E402
from engine.runner import simulate  # noqa: E402
from protocol.scenario.parse import parse_scenario  # noqa: E402
from protocol.scenario.spec import Scenario  # noqa: E402


def grid_scenario(side: int = 10, spacing: float = 1.0, duration: float = 180.0,
                  rows: int | None = None) -> Scenario:
    """rows x side robots in a grid formation, 4-neighbour grid graph, leader in the middle,
    tracking a circle of 20 m radius; no static obstacles (robots still avoid each other)."""
    robots, edges = [], []
    rows = rows or side
    centre, centre_row = (side - 1) / 2, (rows - 1) / 2
    for row in range(rows):
        for col in range(side):
            z = [(col - centre) * spacing, (row - centre_row) * spacing]
            rid = f"g{row}-{col}"
            robots.append({"id": rid, "pose": [20.0 + z[0] + 0.05 * math.sin(row + 3 * col),
                                               z[1], math.pi / 2], "z": z})
            if col + 1 < side:
                edges.append([rid, f"g{row}-{col + 1}"])
            if row + 1 < rows:
                edges.append([rid, f"g{row + 1}-{col}"])
    leader = f"g{rows // 2}-{side // 2}"
    leader_z = next(r["z"] for r in robots if r["id"] == leader)
    return parse_scenario({
        "name": f"grid-{rows * side}", "robots": robots, "leader": leader,
        "graph": {"edges": edges}, "gains": {"gamma": 1.0, "lambda": 0.85, "k": 0.35},
        "control_point_distance": 0.1, "dt": 0.025, "duration": duration,
        "transition_time": 0.8,
        "reference": {"kind": "circle", "radius": 20.0, "period": 180.0,
                      "center": [-leader_z[0], -leader_z[1]]},
        "robot_security_distance": 0.4})


def run(repeats: int = 3) -> list[dict]:
    network = ("faults=[{model: loss, probability: 0.2}, "
               "{model: latency, latency_ms: 50, jitter_ms: 25, kinds: [state]}]")
    sensing = ("faults=[{model: loss, probability: 0.3, kinds: [sense]}, "
               "{model: sensor, noise_std_m: 0.02}]")
    cases = [("paper-4-agents", load_scenario(ROOT / "configs/paper-4-agents.yaml")),
             ("paper-10-agents", load_scenario(ROOT / "configs/paper-10-agents.yaml")),
             ("grid-100", grid_scenario()),
             # with faults, which message each receiver holds is worked out in Python per step
             ("4 + network", load_scenario(ROOT / "configs/paper-4-agents.yaml", [network])),
             ("10 + network", load_scenario(ROOT / "configs/paper-10-agents.yaml", [network])),
             ("10 + sensing", load_scenario(ROOT / "configs/paper-10-agents.yaml", [sensing]))]
    rows = []
    for name, scenario in cases:
        runs = [simulate(scenario) for _ in range(repeats)]
        best = min(r.wall_s for r in runs)
        rows.append({"case": name, "robots": len(scenario.robots), "steps": scenario.steps,
                     "sim_s": scenario.steps * scenario.dt, "wall_s": best,
                     "steps_per_s": scenario.steps / best,
                     "real_time_factor": scenario.steps * scenario.dt / best,
                     "first_compile_s": runs[0].compile_s})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    rows = run(parser.parse_args().repeats)
    print(f"{'case':<16}{'robots':>7}{'steps':>7}{'sim s':>8}{'wall s':>9}{'steps/s':>10}"
          f"{'x real time':>13}{'compile s':>11}")
    for r in rows:
        print(f"{r['case']:<16}{r['robots']:>7}{r['steps']:>7}{r['sim_s']:>8.0f}{r['wall_s']:>9.3f}"
              f"{r['steps_per_s']:>10.0f}{r['real_time_factor']:>13.0f}{r['first_compile_s']:>11.2f}")


if __name__ == "__main__":
    main()
