"""A bare zenoh-python floor for the lockstep fleet: its topology and traffic, none of its logic.

    python bench/zenoh_floor.py [--robots 4] [--steps 2000]
                                [--variant queue|fifo|direct|direct-tx|all]

One world process and one process per robot, on a neighbour graph (a ring here; bench/fleet.py
passes each scenario's own), connected as the fleet connects them: every process listens on
its own loopback endpoint, every robot dials the world and its lower-numbered neighbours, peer
mode, multicast scouting and gossip off, the fleet's retry and lease settings. Per step: the
world puts each robot's `sense`; a robot puts its `state` (one key per robot, which its
neighbours subscribe to) when its sensing arrives, and its `cmd` once it has every neighbour's
state for the step; the world steps when every `cmd` is in (one wildcard subscription, as the
fleet's). Publishers are express, reliable, real-time priority, blocking on congestion. The
payloads are opaque bytes of the sizes given (bench/fleet.py measures the project's encoded
messages): the first 4 carry the step, the rest is padding. Nothing is decoded, checked,
computed or recorded.

Variants, i.e. how a process gets its samples:
  queue   the project's: Zenoh's callback thread copies the sample into a queue, the main
          thread takes it from there;
  fifo    a FifoChannel handler per subscription, `recv` in the main thread;
  direct  callbacks run in Zenoh's own network thread (`indirect=False`) and do the step there,
          on Zenoh's runtime with one thread for every pool (ONE_THREAD_RUNTIME), keeping
          that thread's Python thread state between calls (`_keep_thread_state`);
  direct-tx  the same, but Zenoh's transmit pool keeps a thread of its own
          (TX_THREAD_RUNTIME): a put from the callback thread that waits for room in a link's
          queue then waits for a thread that can make it, not for the one it holds. What that
          costs the `direct` floor is what a world or robot putting from its delivery thread
          would pay to be safe from that wait.

Prints steps/s over the steps after a warm-up, and the CPU time per step (every thread) of a
robot process and of the world process over the same steps. The processes this starts are
ended on the way out (also on Ctrl-C), and each child dies with its parent (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass

VARIANTS = ("queue", "fifo", "direct", "direct-tx")
CLASSIC_VARIANTS = VARIANTS[:3]
"""The variants `bench/fleet.py` runs by default."""
ONE_THREAD_RUNTIME = ("(rx: (handover: app), acc: (handover: app), tx: (handover: app), "
                      "net: (handover: app), app: (worker_threads: 1))")
"""Zenoh's runtime with every pool handed over to one worker thread: the `direct` variant's (its
callbacks do the work in that thread). The other variants keep Zenoh's default pools."""
TX_THREAD_RUNTIME = ("(rx: (handover: app), acc: (handover: app), tx: (worker_threads: 1), "
                     "net: (handover: app), app: (worker_threads: 1))")
"""`direct-tx`'s: ONE_THREAD_RUNTIME but for the transmit pool, which keeps a thread."""
RUNTIMES = {"direct": ONE_THREAD_RUNTIME, "direct-tx": TX_THREAD_RUNTIME}


def _direct(variant: str) -> bool:
    """Whether the variant does its work in Zenoh's callbacks."""
    return variant in RUNTIMES


_KEPT: set[int] = set()


def _keep_thread_state() -> None:
    """In a callback with `indirect=False` (a thread of Zenoh's runtime, unknown to Python):
    keep this thread's Python thread state instead of having one made and deleted around every
    call (one PyGILState_Ensure left unreleased, once per thread), as the project's transport
    does; a fresh thread state maps and unmaps its frame stack each time."""
    ident = threading.get_ident()
    if ident not in _KEPT:
        _KEPT.add(ident)
        ctypes.pythonapi.PyGILState_Ensure()


def child_env(variant: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    return {**env, "ZENOH_RUNTIME": RUNTIMES[variant]} if _direct(variant) else env
STOP = 0xFFFFFFFF
"""The step number of the world's last `sense`: the robots leave."""


# --- the children -------------------------------------------------------------------------------

def _die_with_parent(parent: int) -> None:
    """SIGTERM when the parent goes, however it goes (killed included): no orphans."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except OSError:
        pass
    if os.getppid() != parent:      # it went before prctl took effect
        os._exit(1)


def _config(listen: str, connect: list[str]):
    """The fleet's session config (protocol/session/transport.py session_config), written out
    here so that the floor imports nothing of the project."""
    import zenoh
    return zenoh.Config.from_json5(json.dumps({
        "mode": "peer",
        "listen": {"endpoints": [listen]},
        "connect": {"endpoints": connect,
                    "retry": {"period_init_ms": 50, "period_max_ms": 250,
                              "period_increase_factor": 1.5}},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": 2000}}},
    }))


def _publisher(session, key: str):
    import zenoh
    return session.declare_publisher(key, express=True,
                                     congestion_control=zenoh.CongestionControl.BLOCK,
                                     priority=zenoh.Priority.REAL_TIME,
                                     reliability=zenoh.Reliability.RELIABLE)


def _payload(step: int, size: int) -> bytes:
    return step.to_bytes(4, "big") + bytes(max(0, size - 4))


def _step_of(sample) -> int:
    return int.from_bytes(sample.payload.to_bytes()[:4], "big")


def _wait_alive(session, keys: list[str], timeout: float = 30.0) -> None:
    """Until a liveliness token is up on each key. A process declares its token after its
    subscriptions, on the same link, so a peer seen alive is one whose subscriptions are known."""
    deadline = time.monotonic() + timeout
    for key in keys:
        while not any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5)):
            if time.monotonic() > deadline:
                raise SystemExit(f"floor: {key} not alive after {timeout:g} s")
            time.sleep(0.01)


def _subscribe(session, key: str, variant: str, on_sample):
    """A subscription as the variant takes samples: `on_sample` (queue, direct), or a channel
    to `recv` from (fifo)."""
    import zenoh
    if variant == "fifo":
        return session.declare_subscriber(key, zenoh.handlers.FifoChannel(1024))
    if _direct(variant):
        return session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))
    return session.declare_subscriber(key, on_sample)      # the project's: indirect (default)


def robot(cfg: dict) -> None:
    import zenoh
    me, run, variant = cfg["id"], cfg["run"], cfg["variant"]
    root = f"floor/{run}"
    neighbours = cfg["neighbours"]
    degree = len(neighbours)
    session = zenoh.open(_config(cfg["listen"], cfg["connect"]))
    state_pub = _publisher(session, f"{root}/robot/{me}/state")
    cmd_pub = _publisher(session, f"{root}/robot/{me}/cmd")
    sizes = cfg["sizes"]
    done = threading.Event()
    lock = threading.Lock()
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    sensed: list[int | None] = [None]
    states: Counter[int] = Counter()
    cpu_from: list[float] = []       # the process's CPU time at the first timed step's sensing

    def offer(kind: str, step: int) -> None:
        """A robot's whole step: state on sensing, command once the neighbours' are in."""
        if kind == "sense":
            if step == STOP:
                done.set()
                return
            if step == cfg["warmup"]:
                cpu_from.append(time.process_time())
            state_pub.put(_payload(step, sizes["state"]))
            sensed[0] = step
        else:
            states[step] += 1
        k = sensed[0]
        if k is not None and states[k] == degree:
            del states[k]
            sensed[0] = None
            cmd_pub.put(_payload(k, sizes["cmd"]))

    def make_callback(kind: str):
        if _direct(variant):
            def on_sample(sample) -> None:
                _keep_thread_state()
                with lock:              # several network threads may deliver at once
                    offer(kind, _step_of(sample))
        else:
            def on_sample(sample) -> None:
                inbox.put((kind, sample.payload.to_bytes()))
        return on_sample

    sense_sub = _subscribe(session, f"{root}/robot/{me}/sense", variant, make_callback("sense"))
    state_subs = [_subscribe(session, f"{root}/robot/{n}/state", variant, make_callback("state"))
                  for n in neighbours]
    # a token lives as long as its object: keep them
    tokens = [session.liveliness().declare_token(f"{root}/alive/{me}")]
    _wait_alive(session, [f"{root}/alive/{n}" for n in neighbours + ["world"]])
    tokens.append(session.liveliness().declare_token(f"{root}/ready/{me}"))
    if _direct(variant):
        done.wait()
    elif variant == "queue":
        while not done.is_set():
            kind, payload = inbox.get()
            offer(kind, int.from_bytes(payload[:4], "big"))
    else:
        while True:
            step = _step_of(sense_sub.recv())
            if step == STOP:
                break
            if step == cfg["warmup"]:
                cpu_from.append(time.process_time())
            state_pub.put(_payload(step, sizes["state"]))
            for sub in state_subs:          # exactly one state per neighbour and step
                sub.recv()
            cmd_pub.put(_payload(step, sizes["cmd"]))
    cpu = time.process_time() - cpu_from[0] if cpu_from else 0.0
    print(json.dumps({"cpu_s": cpu}), flush=True)
    session.close()


def world(cfg: dict) -> None:
    import zenoh
    run, variant, ids = cfg["run"], cfg["variant"], cfg["ids"]
    root, n = f"floor/{run}", len(cfg["ids"])
    steps, warmup = cfg["steps"], cfg["warmup"]
    session = zenoh.open(_config(cfg["listen"], []))
    sense_pubs = [_publisher(session, f"{root}/robot/{rid}/sense") for rid in ids]
    sizes = cfg["sizes"]["sense"]
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    done = threading.Event()
    lock = threading.Lock()
    progress = {"step": 0, "in": 0, "t0": 0.0}

    def sense_all(step: int) -> None:
        for pub, size in zip(sense_pubs, sizes):
            pub.put(_payload(step, size))

    def on_command(sample) -> None:
        if _direct(variant):
            _keep_thread_state()
        with lock:
            progress["in"] += 1
            if progress["in"] < n:
                return
            progress["in"] = 0
            progress["step"] += 1
            if progress["step"] == warmup:
                progress["t0"] = time.perf_counter()
                progress["cpu0"] = time.process_time()
            if progress["step"] == steps:
                done.set()
                return
            sense_all(progress["step"])

    # each command key declared: Zenoh then caches its route (as the fleet's world does)
    routed = [session.declare_keyexpr(f"{root}/robot/{rid}/cmd") for rid in ids]  # noqa: F841
    if _direct(variant):
        sub = session.declare_subscriber(f"{root}/robot/*/cmd",
                                         zenoh.handlers.Callback(on_command, indirect=False))
    elif variant == "fifo":
        sub = session.declare_subscriber(f"{root}/robot/*/cmd", zenoh.handlers.FifoChannel(1024))
    else:
        sub = session.declare_subscriber(
            f"{root}/robot/*/cmd", lambda s: inbox.put(s.payload.to_bytes()))
    token = session.liveliness().declare_token(f"{root}/alive/world")  # noqa: F841 (kept)
    _wait_alive(session, [f"{root}/ready/{rid}" for rid in ids], timeout=60.0)
    t0, cpu0 = time.perf_counter(), time.process_time()
    if _direct(variant):
        sense_all(0)
        done.wait()
        t0, cpu0 = (progress["t0"], progress["cpu0"]) if warmup else (t0, cpu0)
    else:
        for k in range(steps):
            if k == warmup:
                t0, cpu0 = time.perf_counter(), time.process_time()
            sense_all(k)
            for _ in range(n):
                if variant == "fifo":
                    sub.recv()
                else:
                    inbox.get()
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    sense_all(STOP)
    time.sleep(0.2)                 # let the stop go out before the session closes
    print(json.dumps({"steps_per_s": (steps - warmup) / elapsed, "steps": steps - warmup,
                      "cpu_s": cpu}), flush=True)
    session.close()


# --- the parent ---------------------------------------------------------------------------------

def _free_ports(count: int) -> list[int]:
    socks = [socket.socket() for _ in range(count)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def ring(n: int) -> list[list[int]]:
    return [sorted({(i - 1) % n, (i + 1) % n} - {i}) for i in range(n)]


def end_processes(procs: list[subprocess.Popen]) -> None:
    """Terminate the floor's processes that are still running (only ours, by pid), then kill
    any that do not leave within 3 s."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=3)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run_child(child: str, parent: int, world, robot) -> None:
    """A child's whole life: die with the parent, leave Ctrl-C to it, play its role."""
    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent ends us on Ctrl-C
    cfg = json.loads(child)
    (world if cfg["role"] == "world" else robot)(cfg)


def process_configs(graph: list[list[int]], sizes: dict[str, int | list[int]],
                    ids: list[str] | None, variant: str, steps: int,
                    warmup: int) -> list[dict]:
    """The world's config, then each robot's: the keys' run name, loopback endpoints (every
    robot dials the world and its lower-numbered neighbours) and payload sizes (`sizes`: each
    kind one size or one per robot)."""
    n = len(graph)
    ids = list(ids) if ids is not None else [f"r{i + 1}" for i in range(n)]

    def size_of(kind: str, i: int) -> int:
        value = sizes[kind]
        return value[i] if isinstance(value, list) else value
    ep = [f"tcp/127.0.0.1:{p}" for p in _free_ports(n + 1)]          # ep[n] is the world's
    common = {"run": f"{os.getpid()}-{time.monotonic_ns() % 10 ** 9}", "variant": variant,
              "warmup": warmup}
    configs = [{**common, "role": "world", "listen": ep[n], "ids": ids, "steps": steps,
                "sizes": {"sense": [size_of("sense", i) for i in range(n)]}}]
    for i, nbrs in enumerate(graph):
        configs.append({**common, "role": "robot", "id": ids[i], "listen": ep[i],
                        "sizes": {k: size_of(k, i) for k in ("state", "cmd")},
                        "neighbours": [ids[j] for j in nbrs],
                        "connect": [ep[n]] + [ep[j] for j in nbrs if j < i]})
    return configs


@dataclass
class FloorResult:
    steps_per_s: float
    robot_cpu_ms: float
    """A robot process's CPU time per timed step, every thread (the mean of the robots) [ms]"""
    world_cpu_ms: float
    """The world process's CPU time per timed step, every thread [ms]"""


def run_floor(graph: list[list[int]], sizes: dict[str, int | list[int]], steps: int = 2000,
              variant: str = "queue", ids: list[str] | None = None, warmup: int | None = None,
              timeout: float = 600.0) -> FloorResult:
    """Steps per second and CPU per step of the bare floor on `graph` (robot index -> neighbour
    indices), with payloads of `sizes` bytes: {"sense", "state", "cmd"}, each one size or one
    per robot (a command's size grows with its robot's neighbours); `ids` the robots' names (in
    the keys). Timed over the steps after `warmup`."""
    if variant not in VARIANTS:
        raise ValueError(f"variant {variant!r}: one of {', '.join(VARIANTS)}")
    warmup = min(50, steps // 10) if warmup is None else warmup
    configs = process_configs(graph, sizes, ids, variant, steps, warmup)
    w, *robots = run_processes(__file__, configs, variant, timeout, "floor")
    timed = w["steps"]
    return FloorResult(w["steps_per_s"],
                       sum(r["cpu_s"] for r in robots) / len(robots) / timed * 1e3,
                       w["cpu_s"] / timed * 1e3)


def run_processes(script: str, configs: list[dict], variant: str, timeout: float,
                  what: str) -> list[dict]:
    """Run `script --child CFG` for every config (the world's first) until each has printed
    its report, its last line of JSON; the reports in the same order. Every process is ended
    on the way out, and a failed one raises with the tail of their standard error."""
    procs: list[subprocess.Popen] = []
    with tempfile.TemporaryFile("w+") as log:
        try:
            for cfg in configs:
                procs.append(subprocess.Popen(
                    [sys.executable, script, "--child", json.dumps(cfg),
                     "--parent", str(os.getpid())],
                    stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL, text=True,
                    env=child_env(variant)))
            deadline = time.monotonic() + timeout
            # each child prints one line at its end: a pipe holds it until it is read
            outs = [p.communicate(timeout=max(1.0, deadline - time.monotonic()))[0]
                    for p in procs]
            if any(p.returncode != 0 or not out.strip() for p, out in zip(procs, outs)):
                log.seek(0)
                raise RuntimeError(f"{what}: a process failed:\n" + log.read()[-2000:])
            return [json.loads(out.strip().splitlines()[-1]) for out in outs]
        finally:
            end_processes(procs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=4)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--variant", default="queue", choices=VARIANTS + ("all",))
    parser.add_argument("--sizes", default="230,160,280",
                        help="sense,state,cmd payload bytes (bench/fleet.py measures them)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--parent", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        run_child(args.child, args.parent, world, robot)
        return
    sense, state, cmd = (int(x) for x in args.sizes.split(","))
    sizes = {"sense": sense, "state": state, "cmd": cmd}
    for variant in VARIANTS if args.variant == "all" else (args.variant,):
        r = run_floor(ring(args.robots), sizes, args.steps, variant)
        print(f"{args.robots} robots (ring), {variant:>6}: {r.steps_per_s:8.0f} steps/s, CPU "
              f"per step {r.robot_cpu_ms:.3f} ms a robot, {r.world_cpu_ms:.3f} ms the world",
              flush=True)


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:       # run_floor has ended its processes on the way out
        raise SystemExit(130) from None
