"""A fleet router: the one Zenoh session in router mode that a secure run's processes connect to.

`python -m orchestrator.security.router --config FILE --denials FILE` opens a router from a JSON config
(written by the orchestrator: an mTLS-only listener, the run's access rules) and serves until
SIGTERM/SIGINT or until the process that started it is gone. On one machine `fleet run
--secure` starts one and tears it down; across hosts each `fleet host` daemon starts one per
run (with `--token fleet/hosts/<name>`) and stops it when the run is over.

What the rules denied: Zenoh (1.10) logs each access-control decision at TRACE on its
access-control target, allowed ones too, and when it first meets a key on a link it logs the
whole table of permissions it caches for it (those lines are not decisions). The router's
standard output, where Zenoh logs, is a pipe read by a thread of the router itself
(`DenialCounter`): it counts the denials by identity, message, flow and key, keeps only
denials (the first `KEPT_DENIAL_LINES`) and Zenoh's errors for the log, and the count is
written as JSON when the router stops. No payload, certificate or key is ever in those lines.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any, BinaryIO, TextIO

ACCESS_LOG_TARGET = "zenoh::net::routing::interceptor::access_control"
RUST_LOG = f"error,{ACCESS_LOG_TARGET}=trace"
"""The log filter a router runs with: errors, and every access-control decision."""
KEPT_DENIAL_LINES = 200
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_CACHING = re.compile(r"ACL \((\w+)\): caching permissions for `([^`]*)`")
_CACHED_ALLOWED = re.compile(r":?\s*Using cached result: [0-9a-f]+ is authorized to .+? "
                             r"\((?:ingress|egress)\) on \S+")
"""The fast path's line: what `_DECISION` takes, from the cache, allowed, naming no one."""
_DECISION = re.compile(r"(?:Using cached result: )?(?P<zid>[0-9a-f]+)(?: on \S*?"
                       r"CertCommonName\((?P<cn>[^)]*)\)\S*)? is (?P<verdict>un)?authorized to "
                       r"(?P<what>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)")


class DenialCounter:
    """Reads Zenoh's access-control log lines and counts the denials among the decisions.

    A permission-table block ("caching permissions for `K`") lists, on one thread, one line per
    message kind for K; those are skipped. Every other verdict line is a decision. A decision
    read from the cache names the remote by its Zenoh id only; the block lines name its
    certificate's CN, so the id is mapped to the CN from them."""

    def __init__(self) -> None:
        self.denied: Counter[tuple[str, str, str, str]] = Counter()
        self.allowed = 0
        self.cn_of: dict[str, str] = {}
        self._block: dict[str, tuple[str, str, set[str]]] = {}   # thread -> (flow, key, seen)

    def feed(self, raw: str) -> bool:
        """Take one log line; True if it is a decision to keep in the log (a denial).

        A router logs a line or more per message it routes, so this is on its hot path. The
        patterns are searched in the message only, after the target: searched from the line's
        start, the decision pattern tried every hex digit of the timestamp and the target first
        (20 of the 34 us a line took). The most common line, an allowed decision from Zenoh's
        cache, is counted on a fast path (2-3 us) that comes to what the full path does."""
        at = raw.find(ACCESS_LOG_TARGET)
        if at >= 0 and "\x1b" not in raw and \
                _CACHED_ALLOWED.match(raw, at + len(ACCESS_LOG_TARGET)):
            opened = raw.find("ThreadId(", 0, at)
            thread = raw[opened + len("ThreadId("):raw.find(")", opened, at)] if opened >= 0 \
                else ""
            if thread.isdigit():        # else the full path says what the line is
                # names no one (no certificate), and ends a permission-table block of its
                # thread: a table's lines are never from the cache
                self._block.pop(thread, None)
                self.allowed += 1
                return False
        line = _ANSI.sub("", raw) if "\x1b" in raw else raw
        at = line.find(ACCESS_LOG_TARGET)
        if at < 0:
            return False
        thread = (_THREAD.search(line, 0, at) or [None, ""])[1]
        message = line[at + len(ACCESS_LOG_TARGET):]
        caching = _CACHING.search(message)
        if caching:
            self._block[thread] = (caching[1], caching[2], set())
            return False
        match = _DECISION.search(message)
        if match is None:
            return False
        if match["cn"]:
            self.cn_of[match["zid"]] = match["cn"]
        block = self._block.get(thread)
        what = match["what"].replace("Declare/Undeclare ", "Declare ")
        if block is not None and (match["flow"], match["key"]) == block[:2] and \
                what not in block[2] and "Using cached result" not in message:
            block[2].add(what)
            return False
        self._block.pop(thread, None)
        if match["verdict"] is None:
            self.allowed += 1
            return False
        who = match["cn"] or self.cn_of.get(match["zid"], match["zid"])
        self.denied[(who, what.lower().replace(" ", "_"), match["flow"], match["key"])] += 1
        return True

    def summary(self, prefix: str = "") -> dict[str, Any]:
        """Denials on keys under `prefix` (e.g. one run's `fleet/<run>/`): in all, by
        identity, message and flow (`r1 put ingress`), and by key."""
        by_who: Counter[str] = Counter()
        by_key: Counter[str] = Counter()
        for (who, what, flow, key), n in self.denied.items():
            if key.startswith(prefix):
                by_who[f"{who} {what} {flow}"] += n
                by_key[key] += n
        return {"denied": sum(by_who.values()), "by_identity": dict(sorted(by_who.items())),
                "by_key": dict(sorted(by_key.items()))}


def count_from(stream: BinaryIO, counter: DenialCounter, log: TextIO,
               lock: threading.Lock) -> None:
    """Until EOF: count every line, pass on denials (up to KEPT_DENIAL_LINES) and anything
    that is not an access-control line (Zenoh's errors)."""
    kept = 0
    for raw in stream:
        text = raw.decode("utf-8", "replace")
        with lock:
            decision = ACCESS_LOG_TARGET in text
            denial = counter.feed(text)
        if (denial and kept < KEPT_DENIAL_LINES) or not decision:
            kept += denial
            log.write(_ANSI.sub("", text))
            log.flush()


class CountedLog:
    """Zenoh's log (this process's fd 1) goes through a pipe into a DenialCounter; print()
    still reaches the real standard output."""

    def __init__(self) -> None:
        self.counter = DenialCounter()
        self.lock = threading.Lock()
        real = os.dup(1)
        read_end, write_end = os.pipe()
        os.dup2(write_end, 1)
        os.close(write_end)
        self.log = os.fdopen(real, "w", buffering=1)
        sys.stdout = self.log
        self.thread = threading.Thread(
            target=count_from, args=(os.fdopen(read_end, "rb"), self.counter, self.log,
                                     self.lock), name="denial-counter", daemon=True)
        self.thread.start()

    def summary(self, prefix: str = "") -> dict[str, Any]:
        with self.lock:
            return self.counter.summary(prefix)

    def close(self, timeout: float = 2.0) -> None:
        """Zenoh is closed: end the pipe and wait for the last lines to be counted."""
        os.close(1)
        self.thread.join(timeout)


def serve(config: dict[str, Any], denials: Path | None, token: str | None = None) -> int:
    from protocol.atomic_files import write_bytes
    from protocol.shell import interrupt_on_signals
    import zenoh

    interrupt_on_signals()
    log = CountedLog()
    os.environ["RUST_LOG"] = RUST_LOG
    zenoh.init_log_from_env_or("error")
    try:
        with zenoh.open(zenoh.Config.from_json5(json.dumps(config))) as session:
            # a host's run router stands for its host in the run: the orchestrator sees the
            # host go when this token goes (the daemon's own token is on another network)
            _alive = session.liveliness().declare_token(token) if token else None
            print(f"router: serving on {', '.join(config['listen']['endpoints'])} "
                  f"(zid {session.zid()})", flush=True)
            while True:
                time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        log.close()
        from protocol.shell import process_usage
        summary = {**log.summary(), "cpu_s": process_usage()["cpu_s"]}
        if denials is not None:
            write_bytes(denials, json.dumps(summary, indent=1).encode())
        print(f"router: stopped; the rules denied {summary['denied']} messages", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m orchestrator.security.router",
                                     description="A fleet's router (mTLS, access rules).")
    parser.add_argument("--config", type=Path, required=True,
                        help="the router's Zenoh config (JSON)")
    parser.add_argument("--denials", type=Path, default=None,
                        help="where to write what the rules denied (JSON), at the stop")
    parser.add_argument("--token", default=None, metavar="KEY",
                        help="a liveliness token to declare while serving (a host's run "
                             "router declares its host's)")
    args = parser.parse_args(argv)
    from protocol.shell import leave_when_orphaned
    leave_when_orphaned()
    try:
        config = json.loads(args.config.read_text())
    except (OSError, ValueError) as err:
        print(f"router: error: {args.config}: {err}", file=sys.stderr)
        return 2
    return serve(config, args.denials, args.token)


if __name__ == "__main__":
    sys.exit(main())
