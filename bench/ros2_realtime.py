"""Robots over ROS 2 in realtime: the ROS 2 world against `fleet ros2-sim`, beside the same fleet
with the simulated world, in one run of this script.

    sudo python bench/ros2_realtime.py [--robots 4,10,25] [--seconds 20] [--dt 0.025]
                              [--ticks odometry,clock]

For each fleet size (a generated ring formation: `fleet generate ring`), realtime runs at
1 / dt Hz inside a network namespace that has only loopback (DDS discovery is multicast; nothing
leaves the machine; needs root and iproute2):

- `ros2`: `fleet ros2-sim` (realtime, its own 40 Hz clock) and `fleet run --world ros2`, once
  per `ros2.tick` in `--ticks` (`odometry`: the world's ticks follow the odometry's phase;
  `clock`: they stay at start + k dt);
- `sim`: `fleet run --realtime`, the world's own bodies.

It prints the missed robot-periods (the command applied over a period not computed from that
period's sensing), the robot-periods computed with some neighbour's state of an earlier period
(a robot's deadline came first: `stale_inputs`), the world's odometry-to-command latency (from an odometry's arrival at the
world to the publication of the command computed from it) p50 / p99, and the CPU per
robot-period: the fleet processes' loops (robots and world, every thread) over robots x steps,
and for `ros2` also `fleet ros2-sim`'s whole process (start-up included) beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_namespace import LoopbackNamespace  # noqa: E402
from protocol.scenario.generators import GeneratorSpec, generate, scenario_yaml  # noqa: E402


def _fleet_run(ns: LoopbackNamespace, config: Path, out: Path, *extra: str) -> dict:
    done = ns.run(ns.fleet("run", str(config), "--out", str(out), "--quiet", "--no-figures",
                           "--no-recording", *extra), timeout=900)
    if done.returncode != 0:
        raise SystemExit(f"fleet run {' '.join(extra)} failed: {done.stderr.strip()}")
    return json.loads((out / "stats.json").read_text())


def _figures(stats: dict, robots: int, steps: int) -> dict:
    procs = stats["processes"]
    world = procs["world"]
    loops = sum(p.get("loop_cpu_s", 0.0) for p in procs.values())
    slots = robots * steps
    latency = world.get("bodies", {}).get("odometry_to_command_ms", {})
    stale = sum(p.get("stale_inputs", 0) for name, p in procs.items() if name != "world")
    return {"missed": world.get("missed_commands", 0) / slots, "stale": stale / slots,
            "p50": latency.get("p50"), "p99": latency.get("p99"),
            "cpu_ms": 1e3 * loops / slots}


def measure(ns: LoopbackNamespace, robots: int, seconds: float, dt: float, folder: Path,
            ticks: list[str]) -> dict:
    """{world: figures}: `ros2 <tick>` for each tick, and `sim`."""
    data = generate(GeneratorSpec("ring", robots, duration=seconds, seed=1))
    data["dt"] = dt
    steps = round(seconds / dt)
    rows = {}
    for tick in ticks:
        config = folder / f"ring-{robots}-{tick}.yaml"
        config.write_text(scenario_yaml({**data, "ros2": {"tick": tick}}))
        sim = ns.start(ns.fleet("ros2-sim", str(config), "--quiet"))
        try:
            ros2 = _figures(_fleet_run(ns, config, folder / f"ros2-{robots}-{tick}", "--world",
                                       "ros2"), robots, steps)
        finally:
            sim.send_signal(signal.SIGTERM)
            _, _, usage = os.wait4(sim.pid, 0)
        ros2["sim_cpu_ms"] = 1e3 * (usage.ru_utime + usage.ru_stime) / (robots * steps)
        rows[f"ros2 {tick}"] = ros2
    config = folder / f"ring-{robots}.yaml"
    config.write_text(scenario_yaml(data))
    rows["sim"] = _figures(_fleet_run(ns, config, folder / f"sim-{robots}", "--realtime"),
                           robots, steps)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", default="4,10,25", help="fleet sizes (4,10,25)")
    parser.add_argument("--seconds", type=float, default=20.0, help="each run's length (20)")
    parser.add_argument("--dt", type=float, default=0.025, help="the period (0.025: 40 Hz)")
    parser.add_argument("--ticks", default="odometry,clock",
                        help="the ros2.tick of each ROS 2 run (odometry,clock)")
    args = parser.parse_args()
    ticks = [t.strip() for t in args.ticks.split(",") if t.strip()]
    if not set(ticks) <= {"odometry", "clock"}:
        raise SystemExit(f"--ticks: odometry and/or clock, got {args.ticks}")
    if os.geteuid() != 0:
        raise SystemExit("bench/ros2_realtime.py makes a network namespace: run it as root")
    sizes = [int(n) for n in args.robots.split(",") if n.strip()]
    print(f"realtime at {1 / args.dt:g} Hz, {args.seconds:g} s a run, ring formations; "
          f"{os.cpu_count()} cores")
    print(f"{'robots':>6} {'world':>13} {'missed %':>9} {'stale %':>8} {'odom->cmd p50 ms':>17} "
          f"{'p99 ms':>7} {'CPU ms/robot-period':>20} {'ros2-sim CPU':>13}")
    with LoopbackNamespace() as ns, tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            started = time.monotonic()
            row = measure(ns, n, args.seconds, args.dt, Path(tmp), ticks)
            for world, f in row.items():
                p50 = "-" if f["p50"] is None else f"{f['p50']:.1f}"
                p99 = "-" if f["p99"] is None else f"{f['p99']:.1f}"
                extra = f"{f['sim_cpu_ms']:.2f}" if "sim_cpu_ms" in f else "-"
                print(f"{n:>6} {world:>13} {100 * f['missed']:>9.2f} {100 * f['stale']:>8.2f} "
                      f"{p50:>17} {p99:>7} "
                      f"{f['cpu_ms']:>20.2f} {extra:>13}", flush=True)
            print(f"       ({time.monotonic() - started:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
