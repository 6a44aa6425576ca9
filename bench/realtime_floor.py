"""A bare zenoh-python floor for the realtime fleet: its topology, clock and traffic, none of its
logic.

    python bench/realtime_floor.py [--robots 50] [--seconds 10] [--variant queue|direct]

The processes, links, keys, session settings and payload sizes of bench/zenoh_floor.py (which
see), on the realtime fleet's clock at dt = 25 ms: the world wakes at every tick k dt, counts a
missed period for each robot whose latest command is not from the period before, and puts each
robot's `sense` of period k. A robot puts its `state` when its sensing arrives and its `cmd` as
soon as every neighbour's state of the period is in, or at three quarters of the period with what
it has (a stale period). Publishers are express, reliable, real-time priority and drop on
congestion, as the realtime fleet's. Each payload carries its step and its send time (wall
clock), so a receiver measures every message's age as the fleet does (sense and state). Nothing
is decoded, checked, computed, integrated or recorded.

Variants, i.e. how a robot gets its samples (the world takes commands in a callback that only
notes the step, and puts the sensings from its main thread):
  queue   Zenoh's callback thread queues the sample, the main thread takes it from there and
          wakes for the deadline itself; Zenoh's default runtime pools;
  direct  callbacks run in Zenoh's network thread (`indirect=False`) and do the work there; the
          main thread only wakes for the deadline; every process on Zenoh's runtime with one
          thread for every pool (bench/zenoh_floor.py's ONE_THREAD_RUNTIME), keeping that
          thread's Python thread state between calls.

Prints missed robot-periods, stale periods, late world ticks and the message age p50 / p99 (the
largest of the robots') over the periods after a one-second warm-up, and the CPU time per period
(every thread) of a robot process and of the world process over the same periods.
"""

from __future__ import annotations

import argparse
import json
import queue
import struct
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from zenoh_floor import (  # noqa: E402
    _config, _keep_thread_state, _wait_alive, process_configs, ring, run_child, run_processes)

VARIANTS = ("queue", "direct")
DT = 0.025
ANSWER_FRACTION = 0.75
"""A robot computes with the latest states this part of a period after the period began (phase
locked to the world's ticks, as the fleet's robots are)."""
LATE_FRACTION = 0.25
"""A world tick this part of a period late counts as late."""
STOP = 0xFFFFFFFF
"""The step of the world's last `sense` (put on a blocking publisher: a dropped stop would leave
a robot waiting)."""
SILENCE_S = 5.0
"""A robot that has heard no sensing for this long since its last one leaves anyway."""
HEADER = struct.Struct(">Idd")
"""step, send time and the period's start (both time.time())."""


def _publisher(session, key: str):
    import zenoh
    return session.declare_publisher(key, express=True,
                                     congestion_control=zenoh.CongestionControl.DROP,
                                     priority=zenoh.Priority.REAL_TIME,
                                     reliability=zenoh.Reliability.RELIABLE)


def _payload(step: int, size: int, tick: float = 0.0) -> bytes:
    return HEADER.pack(step, time.time(), tick) + bytes(max(0, size - HEADER.size))


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q / 100 * len(ordered)))]


def robot(cfg: dict) -> None:
    import zenoh
    me, root, variant = cfg["id"], f"floor/{cfg['run']}", cfg["variant"]
    neighbours, sizes, warmup = cfg["neighbours"], cfg["sizes"], cfg["warmup"]
    session = zenoh.open(_config(cfg["listen"], cfg["connect"]))
    state_pub = _publisher(session, f"{root}/robot/{me}/state")
    cmd_pub = _publisher(session, f"{root}/robot/{me}/cmd")
    lock = threading.Lock()
    done = threading.Event()
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    ages: list[float] = []
    heard: dict[str, int] = {n: -1 for n in neighbours}   # newest state step per neighbour
    period = {"step": -1, "deadline": float("inf"), "answered": True, "stale": 0,
              "sensed": time.time()}
    cpu_from: list[float] = []    # the process's CPU time at the first counted period's sensing

    def answer(stale: bool) -> None:
        period["answered"] = True
        period["stale"] += stale and period["step"] >= warmup
        cmd_pub.put(_payload(period["step"], sizes["cmd"]))

    def answer_if_ready() -> None:
        if not period["answered"] and all(step >= period["step"] for step in heard.values()):
            answer(stale=False)

    def offer(sender: str, payload: bytes, received: float) -> None:
        step, sent, tick = HEADER.unpack_from(payload)
        if sender == "world":
            if step == STOP:
                done.set()
                inbox.put(None)
                return
            if step >= warmup:
                ages.append(received - sent)
                if not cpu_from:
                    cpu_from.append(time.process_time())
            if not period["answered"]:          # the last period's deadline went unnoticed
                answer(stale=True)
            period.update(step=step, deadline=tick + ANSWER_FRACTION * DT, answered=False,
                          sensed=received)
            state_pub.put(_payload(step, sizes["state"]))
        else:
            if step >= warmup:
                ages.append(received - sent)
            heard[sender] = max(heard[sender], step)
        answer_if_ready()

    def past_deadline() -> None:
        if not period["answered"] and time.time() >= period["deadline"]:
            answer(stale=True)

    def make_callback(sender: str):
        if variant == "direct":
            def on_sample(sample) -> None:
                _keep_thread_state()
                with lock:
                    offer(sender, sample.payload.to_bytes(), time.time())
            return zenoh.handlers.Callback(on_sample, indirect=False)
        return lambda sample: inbox.put((sender, sample.payload.to_bytes(), time.time()))

    subs = [session.declare_subscriber(f"{root}/robot/{me}/sense", make_callback("world"))]
    subs += [session.declare_subscriber(f"{root}/robot/{n}/state", make_callback(n))
             for n in neighbours]
    tokens = [session.liveliness().declare_token(f"{root}/alive/{me}")]
    _wait_alive(session, [f"{root}/alive/{n}" for n in neighbours + ["world"]])
    tokens.append(session.liveliness().declare_token(f"{root}/ready/{me}"))
    while not done.is_set():
        now = time.time()
        if period["step"] >= 0 and now - period["sensed"] > SILENCE_S:
            break                   # the world went without a stop that reached this robot
        # nothing to wait for once answered but the next sensing (a busy loop here would hold
        # the GIL from Zenoh's callback thread for its switch interval, 5 ms)
        wait = 1.0 if period["answered"] else max(0.0, min(1.0, period["deadline"] - now))
        if variant == "direct":
            done.wait(wait)
            with lock:
                past_deadline()
            continue
        try:
            item = inbox.get(timeout=wait)
        except queue.Empty:
            item = None
        if item is not None:
            offer(*item)
        past_deadline()
    cpu = time.process_time() - cpu_from[0] if cpu_from else 0.0
    print(json.dumps({"ages": [_percentile(ages, 50), _percentile(ages, 99)],
                      "stale": period["stale"], "cpu_s": cpu}), flush=True)
    del subs, tokens
    session.close()


def world(cfg: dict) -> None:
    import zenoh
    root, ids, periods, warmup = f"floor/{cfg['run']}", cfg["ids"], cfg["steps"], cfg["warmup"]
    session = zenoh.open(_config(cfg["listen"], []))
    sense_pubs = [_publisher(session, f"{root}/robot/{rid}/sense") for rid in ids]
    index = {rid: i for i, rid in enumerate(ids)}
    latest = [-1] * len(ids)

    def on_command(sample) -> None:
        i = index[str(sample.key_expr).split("/")[-2]]
        latest[i] = max(latest[i], HEADER.unpack_from(sample.payload.to_bytes())[0])

    # each command key declared: Zenoh then caches its route (as the fleet's world does)
    routed = [session.declare_keyexpr(f"{root}/robot/{rid}/cmd") for rid in ids]  # noqa: F841
    sub = session.declare_subscriber(f"{root}/robot/*/cmd", on_command)  # noqa: F841 (kept)
    token = session.liveliness().declare_token(f"{root}/alive/world")  # noqa: F841 (kept)
    _wait_alive(session, [f"{root}/ready/{rid}" for rid in ids], timeout=60.0)
    missed = late = 0
    sizes = cfg["sizes"]["sense"]
    t0 = time.monotonic() + 0.2
    wall_t0 = time.time() + (t0 - time.monotonic())
    started = time.perf_counter()
    for k in range(periods + 1):
        tick = t0 + k * DT
        while (remaining := tick - time.monotonic()) > 0:
            time.sleep(remaining)
        counted = k > warmup
        if k == warmup:
            cpu0 = time.process_time()
        late += counted and time.monotonic() - tick > LATE_FRACTION * DT
        if counted:
            missed += sum(step != k - 1 for step in latest)
        if k == periods:
            break
        for pub, size in zip(sense_pubs, sizes):
            pub.put(_payload(k, size, wall_t0 + k * DT))
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu0
    for rid in ids:
        session.put(f"{root}/robot/{rid}/sense", _payload(STOP, HEADER.size),
                    congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.2)                 # let the stop go out before the session closes
    counted_periods = periods - warmup
    print(json.dumps({"missed": missed / (len(ids) * counted_periods), "late": late,
                      "periods": counted_periods, "wall_s": wall, "cpu_s": cpu}), flush=True)
    session.close()


@dataclass
class FloorResult:
    missed_fraction: float
    stale_periods: int
    late_ticks: int
    age_ms_p50: float
    age_ms_p99: float
    world_wall_s: float
    robot_cpu_ms: float
    """A robot process's CPU time per counted period, every thread (the robots' mean) [ms]"""
    world_cpu_ms: float
    """The world process's CPU time per counted period, every thread [ms]"""


def run_realtime_floor(graph: list[list[int]], sizes: dict[str, int | list[int]],
                       seconds: float = 10.0, variant: str = "queue",
                       ids: list[str] | None = None, timeout: float = 600.0) -> FloorResult:
    """The bare realtime floor on `graph` (robot index -> neighbour indices) for `seconds`
    after a one-second warm-up, payloads as in `zenoh_floor.run_floor`."""
    if variant not in VARIANTS:
        raise ValueError(f"variant {variant!r}: one of {', '.join(VARIANTS)}")
    warmup = round(1.0 / DT)
    configs = process_configs(graph, sizes, ids, variant, warmup + round(seconds / DT), warmup)
    w, *robots = run_processes(__file__, configs, variant, timeout, "realtime floor")
    periods = w["periods"]
    return FloorResult(w["missed"], sum(r["stale"] for r in robots), w["late"],
                       max(r["ages"][0] for r in robots) * 1e3,
                       max(r["ages"][1] for r in robots) * 1e3, w["wall_s"],
                       sum(r["cpu_s"] for r in robots) / len(robots) / periods * 1e3,
                       w["cpu_s"] / periods * 1e3)

def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--variant", default="all", choices=VARIANTS + ("all",))
    parser.add_argument("--sizes", default="230,160,280",
                        help="sense,state,cmd payload bytes (bench/fleet.py measures them)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--parent", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        run_child(args.child, args.parent, world, robot)
        return
    sense, state, cmd = (int(x) for x in args.sizes.split(","))
    for variant in VARIANTS if args.variant == "all" else (args.variant,):
        r = run_realtime_floor(ring(args.robots), {"sense": sense, "state": state, "cmd": cmd},
                               args.seconds, variant)
        print(f"{args.robots} robots (ring), {variant:>6}: {r.missed_fraction * 100:6.2f} % "
              f"missed, {r.stale_periods} stale, {r.late_ticks} late ticks, age p50 / p99 "
              f"{r.age_ms_p50:.1f} / {r.age_ms_p99:.1f} ms, world wall {r.world_wall_s:.2f} s, "
              f"CPU per period {r.robot_cpu_ms:.3f} ms a robot, {r.world_cpu_ms:.3f} ms the "
              "world", flush=True)


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:       # run_realtime_floor has ended its processes on the way out
        raise SystemExit(130) from None
