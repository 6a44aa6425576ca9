"""Check that a lockstep `fleet run` reproduces `fleet sim` for every paper case.

    python bench/check_fleet_equals_sim.py [--tolerance 1e-9] [--world ros2] [CONFIG ...]

For each case it runs the fleet of processes and the in-process reference, compares every array
of trajectory.npz, and prints the largest difference per array. Where a case differs by more
than the tolerance it names the first step and array where the two runs part.

With `--world ros2` (root, iproute2 and the `[ros2]` extra), each whole case runs as
`fleet run --world ros2 --lockstep` against `fleet ros2-sim --lockstep` inside a network
namespace that has only loopback (as `bench/ros2_realtime.py`): every pose crosses ROS 2 as an odometry
and every command as a TwistStamped, and the arrays compared are those a ROS 2 run records
(not `exact_rounds`, `live` or `clearance`, which its world computes as any world does).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_namespace import LoopbackNamespace  # noqa: E402
from orchestrator.run.fleet_run import run_fleet  # noqa: E402
from engine.runner import simulate  # noqa: E402
from protocol.scenario.loading import load_scenario  # noqa: E402

PAPER_CASES = ["paper-4-agents", "paper-10-agents", "paper-5-polygons", "paper-3-line",
               "paper-3-circle"]


ROS2_ARRAYS = ("pose", "alpha", "alpha_v", "alpha_dot", "cmd", "cmd_applied", "h", "reference")


def _ros2_run(config: Path, out: Path) -> None:
    """The whole case over ROS 2 in lockstep, into `out`. A range-finder case senses with the
    world's range finder at the reported poses (`ros2.sensing: scenario`; its default there
    is the robots' LaserScans, whose float32 ranges could not be equal to 1e-9 m)."""
    data = yaml.safe_load(config.read_text())
    if data.get("sensing", {}).get("mode") == "range_finder":
        data.setdefault("ros2", {})["sensing"] = "scenario"
        config = out.parent / config.name
        config.write_text(yaml.safe_dump(data, sort_keys=False))
    with LoopbackNamespace() as ns:
        sim = ns.start(ns.fleet("ros2-sim", str(config), "--quiet", "--lockstep"))
        try:
            done = ns.run(ns.fleet("run", str(config), "--world", "ros2", "--lockstep", "--out",
                                   str(out), "--quiet", "--no-figures", "--no-recording"))
        finally:
            ns.stop(sim)
        if done.returncode != 0:
            raise SystemExit(f"fleet run --world ros2 of {config} failed: {done.stderr}")


def compare(config: Path, tolerance: float, world: str) -> bool:
    s = load_scenario(config)
    reference = simulate(s).arrays()
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        if world == "ros2":
            _ros2_run(config, Path(tmp) / "run")
            reference = {k: reference[k] for k in ("robots", *ROS2_ARRAYS)}
        else:
            run_fleet(s, Path(tmp) / "run", show_progress=False)
        with np.load(Path(tmp) / "run" / "trajectory.npz") as data:
            fleet = {k: data[k] for k in data.files}
    elapsed = time.monotonic() - started
    worst, first_part = 0.0, None
    for key, expected in reference.items():
        if key == "robots":
            assert list(fleet[key]) == list(expected)
            continue
        diff = np.abs(fleet[key].astype(float) - expected.astype(float))
        worst = max(worst, float(diff.max(initial=0.0)))
        bad = np.nonzero(diff.reshape(diff.shape[0], -1).max(axis=1) > tolerance)[0]
        if bad.size and (first_part is None or bad[0] < first_part[0]):
            first_part = (int(bad[0]), key)
    ok = first_part is None
    verdict = "equal" if ok else f"PART at step {first_part[0]} in {first_part[1]}"
    print(f"{s.name:<18}{s.steps:>6} steps  fleet {elapsed:6.1f} s  max |diff| {worst:.3g}  "
          f"{verdict}", flush=True)
    return ok


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("configs", nargs="*", type=Path)
    parser.add_argument("--tolerance", type=float, default=1e-9)
    parser.add_argument("--world", choices=("simulated", "ros2"), default="simulated",
                        help="the fleet's world: its own bodies, or robots over ROS 2 "
                             "(`fleet ros2-sim --lockstep`; needs root)")
    args = parser.parse_args()
    if args.world == "ros2":
        from ros2.node import ros2_missing
        if (missing := ros2_missing()) is not None:
            raise SystemExit(f"--world ros2: {missing}")
        if os.geteuid() != 0:
            raise SystemExit("--world ros2 makes a network namespace: run it as root")
    configs = args.configs or [ROOT / "configs" / f"{c}.yaml" for c in PAPER_CASES]
    results = [compare(c, args.tolerance, args.world) for c in configs]
    return 0 if all(results) else 1


if __name__ == "__main__":
    sys.exit(main())
