"""An intruder for tests: a separate process on the same machine that connects to a running
fleet's loopback endpoints and publishes correctly encoded messages, made with the project's
own encoder but without the run's key (it has no way to get it).

    python tests/intruder.py --run RUN --robots r1,r2,r3 --steps N --connect tcp/127.0.0.1:P ...

It waits until it sees every process's liveliness token (so it is connected to each), sends
one round of forgeries, prints `first round sent` on stdout, and goes on sending a round every
20 ms until SIGTERM; then it prints the number of samples it put per key as JSON and exits."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from protocol.wire import keys  # noqa: E402
from protocol.wire.messages import (Command, Control, NemesisOp, Progress, Sense,  # noqa: E402
                                    State, encode, new_run_key)
from protocol.session.transport import session_config  # noqa: E402


def connected_to(session: zenoh.Session, run: str, expected: set[str], timeout: float) -> bool:
    """Until the session sees every `expected` process's liveliness token (it is then
    connected to each); False, said on stderr, if `timeout` s pass first."""
    deadline = time.monotonic() + timeout
    while True:
        seen = {keys.last_chunk(str(r.ok.key_expr)) for r in
                session.liveliness().get(keys.all_alive(run), timeout=1.0) if r.ok}
        if expected <= seen:
            return True
        if time.monotonic() > deadline:
            print(f"not connected to {sorted(expected - seen)}", file=sys.stderr)
            return False
        time.sleep(0.05)


def forgeries(run: str, robots: list[str], steps: int, key: bytes) -> list[tuple[str, bytes]]:
    """What the reviewer's attacker sent: a command and a state with a huge step, a sensing, a
    nemesis order (the old way, as a progress report, and a typed one), one with a non-JSON
    detail, and a stop; plus plausible in-range ones."""
    victim, other = robots[-1], robots[0]
    now = time.time()
    made = []
    for step in (10 ** 9, 1, steps - 1):
        made.append((keys.command(run, victim), Command(
            victim, 1, now, step, 1, 0.0, 3.0, (0.0, 0.0), 0.0, 0.0, (0.0, 0.0), [], [])))
        made.append((keys.state(run, other), State(
            other, 1, now, step, 1, (50.0, 50.0), (5.0, 5.0), 0.0)))
    made.append((keys.sense(run, robots[1]), Sense(
        keys.WORLD, 1, now, 2, 0.05, (9.0, 9.0, 0.0), (0.1, 0.0), True, 0.5, True, [])))
    made.append((keys.progress(run), Progress(
        keys.WORLD, 1, now, 3, steps, "nemesis", json.dumps({"action": "kill",
                                                             "robot": robots[1]}))))
    made.append((keys.progress(run), Progress(
        keys.WORLD, 2, now, 3, steps, "nemesis", "{not json")))
    made.append((keys.nemesis(run), NemesisOp(keys.WORLD, 1, now, 3, 0, "kill", robots[1])))
    made.append((keys.control(run), Control(keys.ORCHESTRATOR, 9, now, "stop", -1)))
    # each made for the key it is put on, as the best forger with that key would
    return [(where, encode(msg, key, where)) for where, msg in made]


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--run", required=True)
    parser.add_argument("--robots", required=True)
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--connect", action="append", default=[])
    parser.add_argument("--timeout", type=float, default=20.0)
    args = parser.parse_args()
    robots = args.robots.split(",")
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    sent: Counter[str] = Counter()
    expected = {keys.WORLD, keys.ORCHESTRATOR, *robots}
    with zenoh.open(session_config([], args.connect)) as session:
        if not connected_to(session, args.run, expected, args.timeout):
            return 1
        made = forgeries(args.run, robots, args.steps, new_run_key())
        first = True
        while not stopping:
            for key, payload in made:
                session.put(key, payload)
                sent[key] += 1
            if first:
                print("first round sent", flush=True)
                first = False
            time.sleep(0.02)
    print(json.dumps(sent), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
