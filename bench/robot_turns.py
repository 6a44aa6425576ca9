"""One realtime robot's turns in a tight loop: the Python a robot spends per period, without
Zenoh's delivery, the kernel or other processes.

    python bench/robot_turns.py [--robots 50] [--periods 1000] [--evict MB] [--profile]

A robot of the grid fleet (an inner one, four neighbours) is built as `fleet run --realtime`
builds it, on a Zenoh session with no peers (its puts go nowhere). Its sensing and its
neighbours' states of each period are encoded beforehand with the run's key and handed to its
turns (`Agent.turn`) as Zenoh would deliver them, with the wall clock the admission sees set to
the period's; every period computes with fresh states (but the first may count as stale: it
loads the compiled law, past its deadline). Prints the time per period (decode,
admission, inputs, the law, encode and put of state and command); `--profile` adds cProfile's
table of the same periods (which inflates every call).

`--evict MB` writes that much memory before every turn (its time left out): a robot of a fleet
is woken among many other processes, which have taken the caches meanwhile, and this is what a
turn costs then. A fleet robot's CPU per period is several times the tight loop's, and this
shows the same ratio: with 4-8 MB (the 2 MB of a core's L2 and more) a period costs 2-4x.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import numpy as np  # noqa: E402
from fleet import scenario_for  # noqa: E402

from agent.clock import RealtimeRobotClock  # noqa: E402
from agent.process import Agent  # noqa: E402
from faults.schedule import FaultSchedule  # noqa: E402
from faults.receiving_stage import ReceivingStage  # noqa: E402
from orchestrator.run.processes import free_ports  # noqa: E402
from protocol.session.transport import Sample, Transport, session_config  # noqa: E402
from protocol.wire import keys  # noqa: E402
from protocol.wire.messages import Sense, State, encode, new_run_key  # noqa: E402

RUN = "robot-turns"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=50, help="grid size (25, 50 or 100)")
    parser.add_argument("--periods", type=int, default=1000)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--evict", type=int, default=0, metavar="MB",
                        help="memory written before every turn (the caches made cold)")
    args = parser.parse_args()
    warm = 100
    total = warm + args.periods * (2 if args.profile else 1)
    s = scenario_for(args.robots, (total + 10) * 0.025)
    rid = max(s.robot_ids, key=lambda r: len(s.neighbours(r)))
    neighbours = [nid for nid, _ in s.neighbours(rid)]
    port, = free_ports(1)
    key = new_run_key()
    with Transport(session_config([f"tcp/127.0.0.1:{port}"], []), key, direct=True) as t:
        clock = RealtimeRobotClock(s.dt)
        agent = Agent(s, rid, RUN, t, clock, ReceivingStage(FaultSchedule.from_scenario(s), True))
        agent.started = True
        agent.alive |= {*neighbours, keys.WORLD, keys.ORCHESTRATOR}
        start = t.now()
        agent.start_wall = start
        clock.t0 = time.monotonic()
        pose = s.robots[s.index_of(rid)].pose
        periods = []
        for k in range(total):
            sent = start + k * s.dt
            periods.append(
                [Sample("sense", keys.sense(RUN, rid), encode(Sense(
                    keys.WORLD, k + 1, sent, k, k * s.dt, pose, (0.0, 0.0), False, 0.0, False,
                    []), key, keys.sense(RUN, rid)), sent + 1e-4)]
                + [Sample("state", keys.state(RUN, n), encode(State(
                    n, k + 1, sent, k, 1, (0.5, -1.0), (0.0, 0.0), 0.0), key,
                    keys.state(RUN, n)), sent + 2e-4)
                   for n in neighbours])

        other_work = np.zeros(args.evict << 17) if args.evict else None   # MB of float64
        evicting = [0.0]

        def run(first: int, count: int) -> None:
            for k in range(first, first + count):
                clock._enter(k)
                # the admission's wall clock at 1 ms into period k
                t.clock_offset_s = time.time() - (start + k * s.dt + 0.001)
                for sample in periods[k]:
                    if other_work is not None:
                        began = time.perf_counter()
                        np.add(other_work, 1.0, out=other_work)
                        evicting[0] += time.perf_counter() - began
                    agent.turn(sample)

        run(0, warm)
        evicting[0] = 0.0
        began = time.perf_counter()
        run(warm, args.periods)
        per_period = (time.perf_counter() - began - evicting[0]) / args.periods
        rejected = sum(sum(c.values()) for c in t.rejected.values())
        cold = f", {args.evict} MB written before each turn" if args.evict else ""
        print(f"robot {rid} ({len(neighbours)} neighbours): {per_period * 1e6:.0f} us per "
              f"period of {len(neighbours) + 1} messages in, 2 out{cold}; {agent.steps_done} "
              f"periods computed, {agent.clock.stale_inputs} stale, {rejected} messages rejected")
        if args.profile:
            profile = cProfile.Profile()
            profile.enable()
            run(warm + args.periods, args.periods)
            profile.disable()
            pstats.Stats(profile).sort_stats("tottime").print_stats(30)


if __name__ == "__main__":
    main()
