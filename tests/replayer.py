"""A replayer for tests: an outsider without the run's key that captures every message of a
running fleet on its loopback endpoints and puts each one again, unchanged, on every other key
of its type (a sensing of r1's on r2's, r3's, ... sensing key; a state, a command, the
statistics likewise), and on its own key where its type has one key per run (control, round,
progress, nemesis, frame).

    python tests/replayer.py --run RUN --robots r1,r2,r3 --connect tcp/127.0.0.1:P ...

It waits until it sees every process's liveliness token, prints `listening`, replays as the
messages come until SIGTERM, prints `replayed every kind` once it has replayed a sensing, a
state and a command, then at the end one JSON line: how many copies it put per key."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from protocol.wire import keys  # noqa: E402
from protocol.session.transport import session_config  # noqa: E402
from intruder import connected_to  # noqa: E402  (beside it in tests/)

PER_ROBOT = {"sense": keys.sense, "state": keys.state, "cmd": keys.command}


def targets(run: str, robots: list[str], processes: list[str], key: str) -> list[str]:
    """Where a message captured on `key` is put again."""
    parts = key.split("/")
    if len(parts) == 5 and parts[2] == "robot" and parts[4] in PER_ROBOT:
        make = PER_ROBOT[parts[4]]
        return [make(run, r) for r in robots if r != parts[3]]
    if len(parts) == 4 and parts[2] == "stats":
        return [keys.stats(run, p) for p in processes if p != parts[3]]
    if key in (keys.control(run), keys.world_round(run), keys.progress(run),
               keys.nemesis(run), keys.frame(run)):
        return [key]
    return []


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", required=True)
    parser.add_argument("--robots", required=True)
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--timeout", type=float, default=60.0)
    args = parser.parse_args()
    robots = args.robots.split(",")
    processes = [keys.WORLD, *robots]
    stopping = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stopping.set())
    put: Counter[str] = Counter()
    kinds: set[str] = set()
    lock = threading.Lock()
    announced = threading.Event()
    with zenoh.open(session_config([], args.connect)) as session:
        if not connected_to(session, args.run, {keys.WORLD, keys.ORCHESTRATOR, *robots},
                            args.timeout):
            return 1
        publishers: dict[str, zenoh.Publisher] = {}

        def replay(sample: zenoh.Sample) -> None:
            if stopping.is_set():
                return
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            with lock:
                for target in targets(args.run, robots, processes, key):
                    if target not in publishers:
                        publishers[target] = session.declare_publisher(target)
                    publishers[target].put(payload)
                    put[target] += 1
                kind = key.rsplit("/", 1)[-1]
                if kind in PER_ROBOT:
                    kinds.add(kind)
                if kinds == set(PER_ROBOT) and not announced.is_set():
                    announced.set()
                    print("replayed every kind", flush=True)

        # not its own puts (a session receives them): each capture is replayed once
        session.declare_subscriber(f"fleet/{args.run}/**", replay,
                                   allowed_origin=zenoh.Locality.REMOTE)
        print("listening", flush=True)
        stopping.wait()
        with lock:
            report = dict(put)
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
