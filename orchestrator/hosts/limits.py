"""What bounds a `fleet host` daemon, and how it tells its refusals.

- A request's size (`max_request_bytes`; `max_rules_bytes` for a secure host's `router`),
  checked by its length before it is copied or decoded (`orchestrator.hosts.requests`).
- A reservation's life: a run that reserved endpoints here and has not started (no `spawn`, no
  `router` for it yet) within `reservation_timeout_s` is torn down, its ports given back and
  its folder removed.
- Reservations per client: at most `max_reservations` runs of one client reserved here and not
  yet started. A client is a Zenoh session, by its zid: the one a request's source info names
  (`RemoteHost` names its session in every request) if a session of that zid is linked to this
  daemon now (Zenoh proved the zid in its handshake); every other request (no source info, or
  a zid not linked here, e.g. a made-up one, or a session reaching a secure host through
  another host's router) counts as one client, `unnamed`, shared by all such.
- Every refusal is one line on stderr naming the op, the peer (its zid and the remote end of
  its link, e.g. `tcp/10.0.0.1:51624`) and why; at most `LINES_PER_FLUSH` lines each time the
  daemon's loop flushes (5 times a second), then one line with how many more were left out.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

UNNAMED = "unnamed"
"""The client of every request whose asker is not a session linked to this daemon."""
LINES_PER_FLUSH = 20
MAX_WHY = 300
"""Characters of a refusal's reason in its line (a made-up op may be long)."""


@dataclass(frozen=True)
class HostLimits:
    max_request_bytes: int = 1 << 20
    """Every request but a secure host's `router` [bytes]: a 10,000-robot reserve is 70 KB."""
    max_rules_bytes: int = 32 << 20
    """A secure host's `router` request, the run's access rules (about 2.3 KB a robot: 32 MiB
    is some 14,000 robots) [bytes]; only the orchestrator's certificate may send one."""
    reservation_timeout_s: float = 60.0
    """How long a reserved run may wait for its start [s]."""
    max_reservations: int = 4
    """Runs of one client reserved and not started."""

    def largest_request(self, secure: bool) -> int:
        return max(self.max_request_bytes, self.max_rules_bytes) if secure \
            else self.max_request_bytes

    def check(self) -> None:
        """ValueError naming the option of a limit that is no limit."""
        if not 64 <= self.max_request_bytes <= 1 << 30:
            raise ValueError("--max-request-bytes: between 64 and 2^30")
        if not 64 <= self.max_rules_bytes <= 1 << 30:
            raise ValueError("--max-rules-bytes: between 64 and 2^30")
        if not 0 < self.reservation_timeout_s <= 86_400:
            raise ValueError("--reservation-timeout: in (0, 86400] s")
        if not 1 <= self.max_reservations <= 10_000:
            raise ValueError("--max-reservations: between 1 and 10000")


@dataclass(frozen=True)
class Peer:
    """Who asked, as far as this daemon can tell."""

    client: str
    """The zid of a session linked here, or `UNNAMED`."""
    shown: str
    """For the log: `zid 35c6... at tcp/10.0.0.1:51624`, or what an unnamed one said."""


def peer_of(source: str | None, linked: Callable[[str], list[str]]) -> Peer:
    """The client of a request whose source info names `source` (`linked(zid)`: the remote
    ends of that session's links here, see `Transport.linked`)."""
    if source is None:
        return Peer(UNNAMED, "an unnamed peer (no source info)")
    remote = linked(source)
    if not remote:
        return Peer(UNNAMED, f"an unnamed peer (says zid {source[:32]!r}, not linked here)")
    return Peer(source, f"zid {source} at {', '.join(remote)}")


class RefusalLog:
    """Refusals, one line each, written by the daemon's loop (never in Zenoh's thread, which
    must not block on a full pipe), at most `LINES_PER_FLUSH` a flush."""

    def __init__(self, host: str, out: TextIO | None = None) -> None:
        self.host = host
        self.out = out
        self._lines: list[str] = []
        self._left_out = 0
        self._lock = threading.Lock()
        self.count = 0

    def refused(self, peer: Peer, op: str | None, why: str) -> None:
        why = " ".join(why.split())
        why = why if len(why) <= MAX_WHY else why[:MAX_WHY] + "..."
        line = f"host {self.host}: refused {op or 'a request'} from {peer.shown}: {why}"
        with self._lock:
            self.count += 1
            if len(self._lines) < LINES_PER_FLUSH:
                self._lines.append(line)
            else:
                self._left_out += 1

    def flush(self) -> None:
        with self._lock:
            lines, left_out = self._lines, self._left_out
            self._lines, self._left_out = [], 0
        if left_out:
            lines.append(f"host {self.host}: {left_out} more refusals not logged (at most "
                         f"{LINES_PER_FLUSH} lines at a time)")
        if lines:
            out = self.out or sys.stderr
            out.write("".join(line + "\n" for line in lines))
            out.flush()
