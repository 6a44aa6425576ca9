"""The wire codec in a tight loop: encode, and decode with every check, per message type.

    python bench/codec.py [--robots 10] [--neighbours 3] [--repeat 20000]

Each message is filled the way the fleet fills it (random, non-round float64 values, the
`live` list and per-neighbour link lists of a fleet of `--robots` robots with `--neighbours`
neighbours each), so the payload sizes are the fleet's. Prints, per type: the encoded size,
encode [us], decode + check [us] (CRC-32, the authentication tag, the fields, finite floats,
the sender) and, for comparison, how long the trailer alone (CRC-32 + tag) takes. The figure
is the best of 5 runs of `--repeat` calls, which on a shared machine is the least disturbed.
"""

from __future__ import annotations

import argparse
import hashlib
import random
import sys
import time
import zlib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.wire import messages as m  # noqa: E402


def samples(robots: int, neighbours: int) -> list:
    rnd = random.Random(1)

    def f() -> float:
        return rnd.uniform(-10.0, 10.0)

    ids = [f"r{i + 1}" for i in range(robots)]
    edges = robots * neighbours // 2
    return [
        m.Sense("world", 812, time.time(), 811, 20.275, (f(), f(), f()), (f(), f()), False, f(),
                True, ids),
        m.State("r2", 1623, time.time(), 811, 1, (f(), f()), (f(), f()), f()),
        m.Command("r2", 812, time.time(), 811, 1, f(), f(), (f(), f()), f(), f(), (f(), f()),
                  [f() for _ in range(neighbours)], [f() for _ in range(neighbours)]),
        m.Round("world", 812, time.time(), 811, 2),
        m.Frame("world", 812, time.time(), 811, 20.275, [f() for _ in range(3 * robots)],
                [f() for _ in range(2 * robots)], [f() for _ in range(2 * robots)],
                [f() for _ in range(robots)], [f() for _ in range(robots)], (f(), f()),
                [f() for _ in range(edges)], [f() for _ in range(edges)],
                [40.0] * robots, []),
        m.Progress("world", 9, time.time(), 811, 8000, "running", ""),
        m.NemesisOp("world", 1, time.time(), 760, 0, "kill", "r3"),
    ]


def best_us(fn, arg, repeat: int) -> float:
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn(arg)
        best = min(best, time.perf_counter() - t0)
    return best / repeat * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--neighbours", type=int, default=3)
    parser.add_argument("--repeat", type=int, default=20000)
    args = parser.parse_args()
    key = m.new_run_key()
    print(f"wire codec ({m.__name__}, WIRE_VERSION {m.WIRE_VERSION}), {args.robots} robots, "
          f"{args.neighbours} neighbours; best of 5 x {args.repeat} calls")
    print(f"{'type':>9}{'bytes':>7}{'encode us':>11}{'decode us':>11}{'trailer us':>12}")
    for msg in samples(args.robots, args.neighbours):
        raw = m.encode(msg, key)
        cls, sender = type(msg), msg.sender
        assert m.decode(raw, cls, sender, key) == msg, cls.TYPE
        enc = best_us(lambda x: m.encode(x, key), msg, args.repeat)
        dec = best_us(lambda x: m.decode(x, cls, sender, key), raw, args.repeat)

        def trailer(x: bytes) -> None:
            zlib.crc32(x[:-4])
            hashlib.blake2b(x[:-20], key=key, digest_size=16).digest()
        tr = best_us(trailer, raw, args.repeat)
        print(f"{cls.TYPE:>9}{len(raw):>7}{enc:>11.2f}{dec:>11.2f}{tr:>12.2f}", flush=True)


if __name__ == "__main__":
    main()
