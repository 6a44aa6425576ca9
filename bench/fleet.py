"""The fleet of processes: lockstep throughput, start-up, per-process CPU and memory, and
realtime missed periods and message ages.

    python bench/fleet.py [--lockstep 4,10,25,100] [--realtime 10,25,50,100] [--seconds 10]
                          [--floor queue,fifo,direct] [--floor-steps 2000]
                          [--realtime-floor queue,direct] [--spawn-robots]

Lockstep cases: the paper's 4-agent (200 s) and 10-agent (180 s) scenarios, and grid formations
of 25 and 100 robots (shortened; the figures are per step). Each is also run in-process for the
ratio to `fleet sim`, and, right after the fleet, as a bare-Zenoh floor (bench/zenoh_floor.py:
the same processes, neighbour graph, keys, session and QoS settings and payload sizes, which
are measured here with the project's encoder, and no project logic) in each of the `--floor`
variants; a second table puts the fleet's steps/s beside the floor's, with the ratio
fleet / best floor (the fraction of what Zenoh alone does on this machine that the fleet does).
Realtime cases run at dt = 25 ms (40 Hz), with the wall time the world took for its ticks (a
world that keeps up takes the simulated time). Both tables give the CPU time per step of a robot
(the robots' mean) and of the world in their loops, every thread, start-up left out: on two
cores, a fleet whose processes need more than the cores give per period cannot keep a realtime
clock. For reference it also prints how often a bare Python loop sleeping to 25 ms deadlines
wakes more than a quarter period late on this machine, which bounds what any realtime process
here can do, and, right after each fleet, runs a bare-Zenoh realtime floor of its own
(bench/realtime_floor.py: the same processes, graph, keys, payload sizes and 40 Hz clock, no
project logic) in each of the `--realtime-floor` variants, side by side with the fleet's missed
periods and message age p99.

A third table gives the world's lockstep step by phase (world/step_phases.py: faults, sense,
publish, receive, admit, record, apply, sinks, in us per step) and its CPU beyond them.

Both floor tables give the floor's CPU per step beside the fleet's (the floor's over its steps
after the warm-up, the fleet's over all of them): what the project's own work adds to what
Zenoh costs. On a machine where the processes keep the cores busy, steps/s follow
CPU: the lockstep ratio fleet / best floor comes out close to the floor's CPU per step (all its
processes) over the fleet's, which the table prints too. The realtime one also gives what the
machine's cores can give each robot-period (a robot's CPU and its share of the world's): a
fleet that needs more cannot keep the clock.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from reference import grid_scenario  # noqa: E402
from realtime_floor import DT, VARIANTS as REALTIME_VARIANTS, run_realtime_floor  # noqa: E402
from zenoh_floor import CLASSIC_VARIANTS, VARIANTS, run_floor  # noqa: E402

from orchestrator.run.fleet_run import run_fleet  # noqa: E402
from orchestrator.run.processes import LocalHost  # noqa: E402
from engine.runner import simulate  # noqa: E402
from protocol.scenario.spec import Scenario  # noqa: E402
from protocol.scenario.loading import load_scenario  # noqa: E402
from protocol.shell import usable_cores  # noqa: E402
from protocol.wire import keys  # noqa: E402
from protocol.wire.messages import Command, Sense, State, encode, new_run_key  # noqa: E402


def scenario_for(n: int, seconds: float | None) -> Scenario:
    overrides = [f"duration={seconds}"] if seconds else []
    if n == 4:
        return load_scenario(ROOT / "configs/paper-4-agents.yaml", overrides)
    if n == 10:
        return load_scenario(ROOT / "configs/paper-10-agents.yaml", overrides)
    side = {25: (5, 5), 50: (10, 5), 100: (10, 10)}.get(n)
    if side is None:
        raise SystemExit(f"no bench scenario with {n} robots (use 4, 10, 25, 50 or 100)")
    return grid_scenario(side[0], rows=side[1], duration=seconds or 20.0)


def sleeper_baseline(periods: int = 400, dt: float = 0.025) -> float:
    t0, late = time.monotonic(), 0
    for k in range(periods):
        deadline = t0 + k * dt
        while (remaining := deadline - time.monotonic()) > 0:
            time.sleep(remaining)
        late += time.monotonic() - deadline > dt / 4
    return late / periods


def per_process(stats: dict) -> tuple[float, float, float]:
    agents = [p for name, p in stats["processes"].items() if name != "world"]
    rss = max(p["max_rss_mb"] for p in agents)
    cpu = sum(p["cpu_s"] for p in agents) / len(agents)
    return rss, cpu, stats["processes"]["world"]["max_rss_mb"]


def cpu_per_step_ms(stats: dict) -> tuple[float, float]:
    """The CPU time a robot (the mean of the robots) and the world spent per step in their
    loops, every thread, start-up left out [ms]."""
    world = stats["processes"]["world"]
    agents = [p for name, p in stats["processes"].items() if name != "world"]
    robot = sum(p["loop_cpu_s"] / max(1, p["steps"]) for p in agents) / len(agents)
    return robot * 1e3, world["loop_cpu_s"] / max(1, world["steps"]) * 1e3


def floor_inputs(s: Scenario) -> tuple[list[list[int]], dict[str, list[int]]]:
    """The scenario's neighbour graph (robot index -> neighbour indices) and the encoded size
    of each robot's sense, state and cmd mid-run (floats are always 8 bytes in msgpack, so
    only the integers' magnitudes and the lists' lengths matter: a step and seq of 5 digits)."""
    key, ids = new_run_key(), list(s.robot_ids)
    graph = [[s.index_of(nid) for nid, _ in s.neighbours(rid)] for rid in ids]
    step, seq, now, x = 12345, 12346, time.time(), 0.123456789
    sizes: dict[str, list[int]] = {"sense": [], "state": [], "cmd": []}
    for rid, nbrs in zip(ids, graph):
        run = "bench"          # the key expression is in the tag, not in the payload
        sizes["sense"].append(len(encode(Sense(keys.WORLD, seq, now, step, step * s.dt,
                                                (x, x, x), (x, x), False, x, True, []), key,
                                         keys.sense(run, rid))))
        sizes["state"].append(len(encode(State(rid, seq, now, step, 1, (x, x), (x, x), x), key,
                                         keys.state(run, rid))))
        sizes["cmd"].append(len(encode(Command(rid, seq, now, step, 1, x, x, (x, x), x, x, (x, x),
                                               [x] * len(nbrs), [x] * len(nbrs)), key,
                                       keys.command(run, rid))))
    return graph, sizes


def lockstep(ns: list[int], short_s: float, floor: list[str], floor_steps: int,
             fork_robots: bool = True) -> None:
    print("lockstep (one process per robot + world):")
    print(f"{'robots':>7}{'steps':>7}{'wall s':>9}{'steps/s':>9}{'x real':>8}{'sim x':>9}"
          f"{'ratio':>8}{'start s':>9}{'agent RSS':>11}{'agent CPU s':>13}{'world RSS':>11}"
          f"{'CPU ms/step robot':>19}{'world':>7}")
    floors, phases = [], []
    for n in ns:
        s = scenario_for(n, None if n in (4, 10) else short_s)
        ref = simulate(s)
        with tempfile.TemporaryDirectory() as tmp:
            result = run_fleet(s, Path(tmp) / "run", show_progress=False,
                               host=LocalHost(fork_robots=fork_robots))
        wall = result.metrics["wall_s"]
        rss, cpu, world_rss = per_process(result.stats)
        robot_ms, world_ms = cpu_per_step_ms(result.stats)
        sim_rtf = s.steps * s.dt / ref.wall_s
        rtf = s.steps * s.dt / wall
        print(f"{n:>7}{s.steps:>7}{wall:>9.2f}{s.steps / wall:>9.0f}{rtf:>8.1f}{sim_rtf:>9.0f}"
              f"{sim_rtf / rtf:>8.0f}{result.startup_s:>9.2f}{rss:>9.0f}MB{cpu:>13.2f}"
              f"{world_rss:>9.0f}MB{robot_ms:>19.3f}{world_ms:>7.3f}", flush=True)
        phases.append((n, result.stats["processes"]["world"]["timing"]["phases_us_per_step"],
                       world_ms))
        if floor:
            # right after the fleet, so that both meet the same load on a shared machine
            graph, sizes = floor_inputs(s)
            steps = min(s.steps, floor_steps if n <= 25 else max(100, floor_steps // 10))
            runs = {v: run_floor(graph, sizes, steps, v, ids=list(s.robot_ids)) for v in floor}
            floors.append((n, s.steps / wall, runs, steps, sizes, robot_ms, world_ms))
    print_phases(phases)
    if floors:
        print("fleet vs a bare-Zenoh floor of its own (bench/zenoh_floor.py; steps/s; the CPU ms "
              "per step of a robot / the world in the best floor and in the fleet; and the "
              "floor's CPU per step, all its processes, over the fleet's):")
        print(f"{'robots':>7}{'payload B':>14}{'floor steps':>12}"
              + "".join(f"{'floor ' + v:>14}" for v in floor)
              + f"{'fleet':>9}{'fleet/best floor':>18}{'CPU best floor':>16}{'CPU fleet':>13}"
              + f"{'CPU floor/fleet':>17}")
        for n, fleet_rate, runs, steps, sizes, robot_ms, world_ms in floors:
            payload = "/".join(str(max(sizes[k])) for k in ("sense", "state", "cmd"))
            best = max(runs.values(), key=lambda r: r.steps_per_s)
            floor_cpu = n * best.robot_cpu_ms + best.world_cpu_ms     # all its processes
            print(f"{n:>7}{payload:>14}{steps:>12}"
                  + "".join(f"{runs[v].steps_per_s:>14.0f}" for v in floor)
                  + f"{fleet_rate:>9.0f}{fleet_rate / best.steps_per_s:>18.2f}"
                  + f"{f'{best.robot_cpu_ms:.2f} / {best.world_cpu_ms:.2f}':>16}"
                  + f"{f'{robot_ms:.2f} / {world_ms:.2f}':>13}"
                  + f"{floor_cpu / (n * robot_ms + world_ms):>17.2f}", flush=True)


def print_phases(rows: list[tuple[int, dict[str, float], float]]) -> None:
    """The world's step by phase (`world.step_phases`), us per step, beside its CPU per step:
    what is left of the CPU beyond the phases is Zenoh's own work and the wake-ups."""
    if not rows:
        return
    names = [name for name in rows[0][1] if name != "waiting"]
    print("the world's lockstep step by phase (world/step_phases.py; us per step, wall time in "
          "whichever thread did it; `other CPU`: the world's CPU beyond them, Zenoh's own):")
    print(f"{'robots':>7}" + "".join(f"{name:>9}" for name in names)
          + f"{'sum':>9}{'other CPU':>11}{'waiting':>10}")
    for n, phase, world_ms in rows:
        work = sum(phase[name] for name in names)
        print(f"{n:>7}" + "".join(f"{phase[name]:>9.1f}" for name in names)
              + f"{work:>9.1f}{world_ms * 1e3 - work:>11.1f}{phase['waiting']:>10.1f}",
              flush=True)


def realtime(ns: list[int], seconds: float, floor: list[str], fork_robots: bool = True) -> None:
    print(f"realtime at 40 Hz for {seconds:g} s (bare sleeper on this machine: "
          f"{sleeper_baseline() * 100:.1f} % of periods woke > 6 ms late):")
    print(f"{'robots':>7}{'missed %':>10}{'stale':>8}{'late w':>8}{'late r':>8}"
          f"{'age p50 ms':>12}{'age p99 ms':>12}{'start s':>9}{'world wall s':>14}"
          f"{'CPU ms/step robot':>19}{'world':>7}")
    floors = []
    for n in ns:
        s = scenario_for(n, seconds)
        with tempfile.TemporaryDirectory() as tmp:
            result = run_fleet(s, Path(tmp) / "run", realtime=True, show_progress=False,
                               host=LocalHost(fork_robots=fork_robots))
        m = result.metrics
        robot_ms, world_ms = cpu_per_step_ms(result.stats)
        print(f"{n:>7}{m['missed_period_fraction'] * 100:>10.2f}{m['stale_input_periods']:>8}"
              f"{m['late_ticks_world']:>8}{m['late_ticks_agents']:>8}"
              f"{m['message_age_ms_p50_max']:>12.2f}"
              f"{m['message_age_ms_p99_max']:>12.2f}{result.startup_s:>9.2f}"
              f"{result.stats['processes']['world']['wall_s']:>14.2f}"
              f"{robot_ms:>19.3f}{world_ms:>7.3f}", flush=True)
        if floor:
            graph, sizes = floor_inputs(s)
            runs = {v: run_realtime_floor(graph, sizes, seconds, v, ids=list(s.robot_ids))
                    for v in floor}
            floors.append((n, m, runs, robot_ms, world_ms))
    if floors:
        cores = usable_cores()
        print("fleet vs a bare-Zenoh realtime floor of its own (bench/realtime_floor.py; "
              "missed % / age p99 ms), and the CPU per robot-period of each (a robot's and its "
              f"share of the world's, ms) beside what {cores} cores give one at 40 Hz:")
        print(f"{'robots':>7}" + "".join(f"{'floor ' + v:>16}" for v in floor) + f"{'fleet':>16}"
              + "".join(f"{'CPU ' + v:>12}" for v in floor) + f"{'CPU fleet':>11}"
              + f"{'cores give':>12}")
        for n, m, runs, robot_ms, world_ms in floors:
            cells = [f"{r.missed_fraction * 100:.2f} / {r.age_ms_p99:.1f}" for r in runs.values()]
            cells.append(f"{m['missed_period_fraction'] * 100:.2f} / "
                         f"{m['message_age_ms_p99_max']:.1f}")
            cpu = [r.robot_cpu_ms + r.world_cpu_ms / n for r in runs.values()]
            cpu.append(robot_ms + world_ms / n)
            print(f"{n:>7}" + "".join(f"{c:>16}" for c in cells)
                  + "".join(f"{c:>12.3f}" for c in cpu[:-1]) + f"{cpu[-1]:>11.3f}"
                  + f"{cores * 1e3 * DT / n:>12.3f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lockstep", default="4,10,25,100",
                        help="robot counts of the lockstep cases, comma-separated (4, 10, 25, "
                             "50 or 100; empty: none)")
    parser.add_argument("--realtime", default="10,25,50,100",
                        help="robot counts of the realtime cases at 40 Hz (empty: none)")
    parser.add_argument("--seconds", type=float, default=10.0,
                        help="simulated seconds of the grid and realtime cases")
    parser.add_argument("--floor", default=",".join(CLASSIC_VARIANTS),
                        help="bare-Zenoh floor variants to run beside each lockstep case "
                             f"({', '.join(VARIANTS)}; empty: none)")
    parser.add_argument("--realtime-floor", default=",".join(REALTIME_VARIANTS),
                        help="bare-Zenoh realtime floor variants to run beside each realtime "
                             f"case ({', '.join(REALTIME_VARIANTS)}; empty: none)")
    parser.add_argument("--floor-steps", type=int, default=2000,
                        help="steps of each floor run up to 25 robots (a tenth above)")
    parser.add_argument("--spawn-robots", action="store_true",
                        help="start each robot as a fresh interpreter, not forked from the "
                             "pre-imported launcher (the start-up before the launcher)")
    args = parser.parse_args()
    floor = [v for v in args.floor.split(",") if v]
    if bad := set(floor) - set(VARIANTS):
        parser.error(f"--floor: unknown variant(s) {', '.join(sorted(bad))}")
    realtime_floor = [v for v in args.realtime_floor.split(",") if v]
    if bad := set(realtime_floor) - set(REALTIME_VARIANTS):
        parser.error(f"--realtime-floor: unknown variant(s) {', '.join(sorted(bad))}")
    if args.lockstep:
        lockstep([int(x) for x in args.lockstep.split(",")], args.seconds, floor,
                 args.floor_steps, not args.spawn_robots)
    if args.realtime:
        realtime([int(x) for x in args.realtime.split(",")], args.seconds, realtime_floor,
                 not args.spawn_robots)


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:       # the fleet and the floor end their processes on the way out
        raise SystemExit(130) from None
