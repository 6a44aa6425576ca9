"""The wire codec in a tight loop: encode, and decode with every check, per message type.

    python bench/codec.py [--robots 10] [--neighbours 3] [--repeat 3000] [--runs 15]
                          [--against REV]

Each message is filled the way the fleet fills it (random, non-round float64 values, the
per-neighbour link lists of a fleet of `--robots` robots with `--neighbours` neighbours each,
a sensing of a step in which no robot is lost), so the payload sizes are the fleet's. Prints,
per type: the encoded size, encode [us], decode + check [us] (CRC-32, the authentication tag,
the fields, finite floats, the sender) and, for comparison, how long the trailer alone (CRC-32 +
tag) takes. The figure
is CPU time of this thread (time.thread_time: the time another process holds the core is not
counted), the best of `--runs` runs of `--repeat` calls each: on a shared machine the least
disturbed one.
`--against REV` also loads protocol/wire/messages.py as it is at git revision REV and times
both codecs in the same invocation, type by type, so that load on the machine hits both alike.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import random
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.wire import messages  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def codec_at(rev: str):
    """protocol/wire/messages.py as it is at `rev`, as a module of its own."""
    text = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:protocol/wire/messages.py"],
                          check=True, capture_output=True, text=True).stdout
    name = f"messages_at_{rev.replace('/', '_').replace('.', '_')}"
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(text)
    spec = importlib.util.spec_from_file_location(name, f.name)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module      # dataclasses looks its module up while making a class
    spec.loader.exec_module(module)
    Path(f.name).unlink()
    return module


def samples(m, robots: int, neighbours: int) -> list:
    rnd = random.Random(1)

    def f() -> float:
        return rnd.uniform(-10.0, 10.0)

    edges = robots * neighbours // 2
    return [
        m.Sense("world", 812, time.time(), 811, 20.275, (f(), f(), f()), (f(), f()), False, f(),
                True, []),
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


def best_us(fn, arg, repeat: int, runs: int) -> float:
    best = float("inf")
    for _ in range(runs):
        t0 = time.thread_time()
        for _ in range(repeat):
            fn(arg)
        best = min(best, time.thread_time() - t0)
    return best / repeat * 1e6


WHERE = "fleet/bench-run/robot/r1/state"
"""The key expression the messages are made for (a codec of wire version 5 or later binds the
tag to it; an older one, given by --against, takes none)."""


def bound(m):
    """encode(msg, key) and decode(raw, cls, sender, key) of codec module `m`, bound to WHERE
    where its version takes a key expression."""
    import inspect
    if "where" in inspect.signature(m.encode).parameters:
        return (lambda msg, key: m.encode(msg, key, WHERE),
                lambda raw, cls, sender, key: m.decode(raw, cls, sender, key, WHERE))
    return m.encode, m.decode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--neighbours", type=int, default=3)
    parser.add_argument("--repeat", type=int, default=3000)
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--against", metavar="REV",
                        help="also time the codec of this git revision (e.g. main)")
    args = parser.parse_args()
    codecs = [("this tree", messages)]
    if args.against:
        codecs.append((args.against, codec_at(args.against)))
    key = messages.new_run_key()
    print(f"wire codec, WIRE_VERSION {messages.WIRE_VERSION}, {args.robots} robots, "
          f"{args.neighbours} neighbours; best of {args.runs} x {args.repeat} calls "
          "[us of CPU per message]")
    head = f"{'type':>9}{'bytes':>7}{'trailer':>9}"
    for label, _ in codecs:
        head += f"{'encode ' + label:>{max(12, len(label) + 9)}}"
        head += f"{'decode ' + label:>{max(12, len(label) + 9)}}"
    print(head)
    per_codec = [samples(m, args.robots, args.neighbours) for _, m in codecs]
    for row in zip(*per_codec):
        first = row[0]
        raw = bound(messages)[0](first, key)

        def trailer(x: bytes) -> None:
            zlib.crc32(x[:-4])
            hashlib.blake2b(x[:-20], key=key, digest_size=16).digest()
        line = f"{first.TYPE:>9}{len(raw):>7}{best_us(trailer, raw, args.repeat, args.runs):>9.2f}"
        for (label, m), msg in zip(codecs, row):
            cls, sender = type(msg), msg.sender
            m_encode, m_decode = bound(m)
            raw = m_encode(msg, key)
            assert m_decode(raw, cls, sender, key) == msg, (label, cls.TYPE)
            width = max(12, len(label) + 9)
            enc = best_us(lambda x: m_encode(x, key), msg, args.repeat, args.runs)
            dec = best_us(lambda x: m_decode(x, cls, sender, key), raw, args.repeat, args.runs)
            line += f"{enc:>{width}.2f}{dec:>{width}.2f}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
