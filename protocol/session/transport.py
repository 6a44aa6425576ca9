"""The one module that touches Zenoh: session config, publishers, subscribers, liveliness.

Zenoh callbacks here never block and never call back into Zenoh: they copy the sample into one
`queue.SimpleQueue` (the inbox) that the process loop drains, so a slow loop can never stall a
link (a subscriber's full FIFO, or a callback that blocks, stops all reception from that peer
until it is drained), and samples from several subscribers are handled in one thread, in arrival
order. The exception is a `direct` session with a handler (`deliver_to`): a robot (either
clock) and the lockstep world do their step in the callback itself, in Zenoh's network thread,
and save the thread hop and the wake-up per message. The session is always closed on the way
out (a declared callback subscriber otherwise keeps the process alive: its thread is not a
daemon, and `atexit` does not help). Counters of sent, received and rejected samples per key
feed the run's message statistics.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import queue
import signal
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import zenoh

from protocol.wire.messages import Message, Rejected, RunCodec
from protocol.session.tls_files import Tls, TlsFilesError

DEFAULT_LEASE_MS = 2000

ONE_THREAD_RUNTIME = ("(rx: (handover: app), acc: (handover: app), tx: (handover: app), "
                      "net: (handover: app), app: (worker_threads: 1))")
"""Zenoh's runtime for a process that does its work where Zenoh delivers (a `direct` session):
every pool handed over to one worker thread. A step is a chain of small messages, each waiting
for the one before, so thread hand-offs cost more than they overlap, and on a busy machine a
process with one thread leaves the cores to the others (bench/fleet.py measures both clocks).
A process that takes its messages from an inbox (the realtime world, the dashboard) keeps
Zenoh's default pools: the realtime world on one thread fell further behind its ticks."""


_KEPT_THREAD_STATES: set[int] = set()


def keep_thread_state() -> None:
    """Keep the Python thread state of the Zenoh thread this runs in for the process's life.

    A callback with `indirect=False` runs in a thread of Zenoh's runtime, which Python does
    not know: each call makes a thread state for it and deletes it on return (PyGILState_Ensure
    and PyGILState_Release), and each new thread state maps and unmaps its own frame stack.
    That was a tenth of the lockstep world's network thread (mmap, munmap and their page
    faults, `perf`). One PyGILState_Ensure left unreleased, once per thread, makes every later
    call reuse the same thread state."""
    ident = threading.get_ident()
    if ident not in _KEPT_THREAD_STATES:
        _KEPT_THREAD_STATES.add(ident)
        ctypes.pythonapi.PyGILState_Ensure()


def use_runtime_for(direct: bool) -> None:
    """Choose Zenoh's runtime for a `direct` process or not, before its first session opens
    (Zenoh reads ZENOH_RUNTIME then). A ZENOH_RUNTIME the user set is left as it is."""
    if direct and "ZENOH_RUNTIME" not in os.environ:
        os.environ["ZENOH_RUNTIME"] = ONE_THREAD_RUNTIME


def _tls_link(tls: Tls, listening: bool) -> dict[str, Any]:
    """Mutual TLS as the only protocol: a process with this link opens no tcp listener of any
    kind, and both ends must show a certificate of the fleet's CA (a connector only sends its
    certificate with `enable_mtls` set on its side too)."""
    side = "listen" if listening else "connect"
    return {"protocols": ["tls"], "tls": {
        "root_ca_certificate": str(tls.ca), "enable_mtls": True,
        f"{side}_certificate": str(tls.cert), f"{side}_private_key": str(tls.key),
        **({"connect_certificate": str(tls.cert), "connect_private_key": str(tls.key)}
           if listening else {})}}


def secure_client_config(connect: list[str], tls: Tls,
                         lease_ms: int = DEFAULT_LEASE_MS) -> zenoh.Config:
    """A client of its host's router: TLS only, nothing listening, no scouting. Every message
    it sends or gets goes through that router, which checks it against this identity."""
    return _secure_config("client", connect, tls, lease_ms)


def secure_peer_config(connect: list[str], tls: Tls,
                       lease_ms: int = DEFAULT_LEASE_MS) -> zenoh.Config:
    """A peer of several routers at once (an orchestrator and the `fleet host` daemons' own
    routers): TLS only, and an explicitly empty listener list, so it listens nowhere (a peer
    left without one would open a listener on every interface)."""
    return _secure_config("peer", connect, tls, lease_ms)


def _secure_config(mode: str, connect: list[str], tls: Tls, lease_ms: int) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps({
        "mode": mode,
        "listen": {"endpoints": []},
        "connect": {"endpoints": connect,
                    "retry": {"period_init_ms": 50, "period_max_ms": 250,
                              "period_increase_factor": 1.5}},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}, **_tls_link(tls, False)}},
    }))


def router_config(listen: list[str], connect: list[str], tls: Tls,
                  access_control: dict[str, Any], lease_ms: int = DEFAULT_LEASE_MS) -> dict:
    """A router with an mTLS-only listener and the access rules; it dials the other routers
    with the same certificate (the plain data, to be written for audit and opened)."""
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect,
                    "retry": {"period_init_ms": 100, "period_max_ms": 1000,
                              "period_increase_factor": 1.5}},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}, **_tls_link(tls, True)}},
        "access_control": access_control,
    }


def session_config(listen: list[str], connect: list[str], *, user_config: str | Path | None = None,
                   lease_ms: int = DEFAULT_LEASE_MS, multicast: bool = False,
                   tls: Tls | None = None) -> zenoh.Config:
    """Peer mode, explicit endpoints, multicast scouting and gossip off, fast connect retries.

    With `user_config` (a JSON5/JSON/YAML file) that file is the base and only the endpoints are
    set on top of it. Peers do not route for each other, so the fleet connects every pair that
    exchanges messages directly. With `tls` (a secure run): a client of the router at
    `connect`, which must not listen."""
    if tls is not None:
        if listen or user_config is not None:
            raise ValueError("a secure client listens nowhere and takes no --zenoh-config")
        return secure_client_config(connect, tls, lease_ms)
    if user_config is not None:
        config = zenoh.Config.from_file(str(user_config))
        config.insert_json5("listen/endpoints", json.dumps(listen))
        config.insert_json5("connect/endpoints", json.dumps(connect))
        return config
    return zenoh.Config.from_json5(json.dumps({
        "mode": "peer",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect,
                    "retry": {"period_init_ms": 50, "period_max_ms": 250,
                              "period_increase_factor": 1.5}},
        "scouting": {"multicast": {"enabled": multicast}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms}}},
    }))


def check_user_config(path: str | Path) -> str | None:
    """None if Zenoh accepts the file as a config base, else Zenoh's reason in one line."""
    if not Path(path).is_file():
        return "no such file"
    try:
        session_config(["tcp/127.0.0.1:0"], [], user_config=path)
        given = zenoh.Config.from_file(str(path))
    except Exception as err:  # zenoh raises ZError (not exported as a type) or TypeError
        return " ".join(str(err).split())
    default = zenoh.Config()
    for key in ("listen/endpoints", "connect/endpoints"):
        value = given.get_json(key)
        if value != default.get_json(key) and json.loads(value) not in ([], {}):
            # the run sets every process's endpoints itself; never change a user's file
            # silently
            return (f"it sets {key} ({value}); the run chooses every process's endpoints "
                    "itself: remove them from the file (use --listen/--connect of "
                    "`fleet run --hosts` for this machine's)")
    return None


class Sample(NamedTuple):
    """One received sample as the loop sees it (a named tuple: one is made per message, and
    a tuple is made in a third of a frozen dataclass's time)."""

    tag: str
    key: str
    payload: bytes
    received: float
    """Receiver wall clock, on the orchestrator's time base [s]"""


class Query(NamedTuple):
    """One query as a limited queryable's answer sees it (`Transport.serve_limited`)."""

    key: str
    payload: bytes | None
    """None: longer than the queryable's limit, and never copied out of Zenoh."""
    size: int
    """The payload's length [bytes]."""
    source: str | None
    """The querier's session id (zid, hex) as the query's source info names it (`query` with
    `named`); None when it names none. The querier says so itself: see `Transport.linked`."""


@dataclass(frozen=True)
class LivelinessChange:
    key: str
    alive: bool
    back: bool | None = None
    """For a token that went: whether it is up again (a rebuilt session's), when the
    receiver has asked (`token_alive`) before handing the change on; None: not asked."""


class Publisher:
    """Express, reliable, real-time priority. `block=True` (lockstep, where a lost message would
    stall the run) waits for room in a full queue; `block=False` (realtime) drops instead."""

    def __init__(self, transport: "Transport", key: str, block: bool) -> None:
        self._transport = transport
        self._codec = transport.codec        # None: a session outside a run (puts nothing)
        congestion = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self._pub = transport.session.declare_publisher(
            key, express=True, congestion_control=congestion,
            priority=zenoh.Priority.REAL_TIME, reliability=zenoh.Reliability.RELIABLE)
        self.key = key
        self.seq = 0

    def next_seq(self) -> int:
        self.seq += 1
        return self.seq

    def put(self, msg: Message) -> None:
        assert self._codec is not None, "a session outside a run sends no run messages"
        self._pub.put(self._codec.encode(msg, self.key))
        self._transport.sent[self.key] += 1


class Transport:
    """A Zenoh session with an inbox and the run's key (every message it sends is tagged with
    it, every message it decodes must be); use as a context manager."""

    def __init__(self, config: zenoh.Config, key: bytes | None,
                 clock_offset_s: float = 0.0, exact_keys: bool = False,
                 direct: bool = False) -> None:
        """`key` None: a session outside any run (a host daemon, `fleet hosts`), which can
        neither send nor take run messages. `exact_keys`: the routers allow only exact-key
        declarations (a secure run), so a process subscribes to each key it needs instead of
        one wildcard. `direct`: subscriptions run their callbacks in Zenoh's own network
        thread (`indirect=False`), so that a handler set with `deliver_to` can do the
        process's work there, with no hop to another thread per message (see there)."""
        self.codec = RunCodec(key) if key is not None else None
        self.key = self.codec.key if self.codec is not None else None
        self.exact_keys = exact_keys
        self.direct = direct
        self._lock = threading.Lock()
        self._handler: Callable[[Sample | LivelinessChange], None] | None = None
        self.close_deadline_s: float | None = None
        """Set by a fleet process's shell: how long `close` may take (see there)."""
        self.clock_offset_s = clock_offset_s
        """This machine's clock minus the orchestrator's [s]: `now()` is the run's time."""
        self.session = zenoh.open(config)
        self.inbox: queue.SimpleQueue[Sample | LivelinessChange | None] = queue.SimpleQueue()
        self.sent: Counter[str] = Counter()
        self.received: Counter[str] = Counter()
        self.rejected: defaultdict[str, Counter[str]] = defaultdict(Counter)
        self._entities: list[Any] = []
        self._key_exprs: list[zenoh.KeyExpr] = []      # declared for routing (`subscribe`)
        self._queries_sent = 0
        self._links: dict[str, set[str]] = {}       # `watch_links`: zid -> remote ends
        self._links_lock = threading.Lock()

    def __enter__(self) -> "Transport":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything and close the session. With `close_deadline_s`, a close that
        has not finished by then ends the process (SIGALRM, default action): closing a
        session whose peer was SIGKILLed mid-conversation was seen to hang for seconds while
        holding the interpreter, and a fleet process must leave within 2 s of its
        orchestrator (it has saved its results before it closes).

        SIGTERM and SIGINT are ignored while it closes: the process is stopping already, and
        a KeyboardInterrupt raised inside Zenoh's close left the session half open, so the
        process never exited (its subscriber thread is not a daemon) until its parent watch
        ended it 3 s later."""
        in_main = threading.current_thread() is threading.main_thread()
        timed = self.close_deadline_s is not None and in_main
        stops = {sig: signal.signal(sig, signal.SIG_IGN)
                 for sig in (signal.SIGTERM, signal.SIGINT)} if in_main else {}
        if timed:
            signal.signal(signal.SIGALRM, signal.SIG_DFL)
            signal.setitimer(signal.ITIMER_REAL, self.close_deadline_s)
        try:
            for entity in reversed(self._entities):
                try:
                    entity.undeclare()
                except Exception:  # already gone with a closing session: nothing to release
                    pass
            self._entities.clear()
            self._key_exprs.clear()       # they go with the session
            if not self.session.is_closed():
                self.session.close()
        finally:
            if timed:
                signal.setitimer(signal.ITIMER_REAL, 0)
            for sig, handler in stops.items():
                signal.signal(sig, handler)

    def publisher(self, key: str, block: bool = True) -> Publisher:
        pub = Publisher(self, key, block)
        self._entities.append(pub._pub)
        return pub

    def subscribe(self, key: str, tag: str, senders_keys: list[str] | None = None) -> None:
        """Samples on `key` into the inbox (or the handler), tagged `tag`. `senders_keys`:
        for a wildcard `key`, the exact keys its samples will come on. Each is declared as a
        key expression of this session, which gives Zenoh's routing a resource for it to keep
        the route in: a sample on a key that has none is routed by matching it against every
        resource the session knows, every time (with 50 robots that was a fifth of the world's
        CPU, most of its network threads', `perf`)."""
        for exact_key in senders_keys or []:
            self._key_exprs.append(self.session.declare_keyexpr(exact_key))
        offset = self.clock_offset_s
        exact = key if "*" not in key else None     # then every sample's key is this one
        if not self.direct:
            put = self.inbox.put

            def on_sample(sample: zenoh.Sample) -> None:
                put(Sample(tag, exact or str(sample.key_expr), sample.payload.to_bytes(),
                           time.time() - offset))
            self._entities.append(self.session.declare_subscriber(key, on_sample))
            return
        lock, inbox, kept = self._lock, self.inbox, _KEPT_THREAD_STATES

        def on_sample_direct(sample: zenoh.Sample) -> None:
            """Into the inbox, or to the handler of `deliver_to`, under the lock (Zenoh delivers
            from several threads, and the handler is not reentrant). One function, not a chain
            of small ones: each call costs, the more so in a process woken among many others,
            whose caches are cold."""
            if threading.get_ident() not in kept:
                keep_thread_state()
            item = Sample(tag, exact or str(sample.key_expr), sample.payload.to_bytes(),
                          time.time() - offset)
            with lock:
                handler = self._handler
                if handler is None:
                    inbox.put(item)
                else:
                    handler(item)
        self._entities.append(self.session.declare_subscriber(
            key, zenoh.handlers.Callback(on_sample_direct, indirect=False)))

    def run_locked(self, work: Callable[[], None]) -> None:
        """`work()` under the lock that `deliver_to`'s handler runs under."""
        with self._lock:
            work()

    def deliver_to(self, handler: Callable[[Sample | LivelinessChange], None] | None) -> None:
        """From now on hand every sample and liveliness change to `handler`, in the thread
        that delivers it, one at a time, beginning with what the inbox holds; None: back to
        the inbox. The handler must not raise, must not wait for another message and must
        not call `deliver_to` (it holds the lock). With `direct` the samples come in Zenoh's
        network thread: while the handler runs, nothing more comes in on that link, which
        is what a lockstep step wants (it needs nothing else until it is done). Only for a
        `direct` session; its liveliness changes stay in the inbox for the loop."""
        assert self.direct, "deliver_to needs a direct session"
        with self._lock:
            self._handler = handler
            queued: list[Sample | LivelinessChange] = []
            while handler is not None:      # what is queued now (the handler may queue more)
                try:
                    queued.append(self.inbox.get_nowait())
                except queue.Empty:
                    break
            kept = [item for item in queued if isinstance(item, LivelinessChange)]
            for item in queued:
                if not isinstance(item, LivelinessChange):
                    handler(item)
            for item in kept:               # for the loop, as every later one (see above)
                self.inbox.put(item)

    def serve(self, key: str, answer: Any) -> None:
        """A queryable: `answer(key, payload) -> bytes | None` runs in Zenoh's thread (it must
        be quick and must not call back into Zenoh); None sends no reply."""
        def on_query(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            reply = answer(str(query.key_expr), payload)
            if reply is not None:
                query.reply(query.key_expr, reply)

        self._entities.append(self.session.declare_queryable(key, on_query))

    def serve_limited(self, key: str, answer: Callable[[Query], bytes | None],
                      max_bytes: int) -> None:
        """A queryable as `serve`, whose `answer(query)` also learns who asks and how much:
        a payload longer than `max_bytes` is handed on as None with its length, never copied
        out of Zenoh (which has the whole message by then: it reassembles a message before it
        delivers it)."""
        def on_query(query: zenoh.Query) -> None:
            body, source = query.payload, query.source_info
            size = len(body) if body is not None else 0
            payload = None if size > max_bytes else body.to_bytes() if body is not None else b""
            reply = answer(Query(str(query.key_expr), payload, size,
                                 str(source.source_id.zid) if source is not None else None))
            if reply is not None:
                query.reply(query.key_expr, reply)

        self._entities.append(self.session.declare_queryable(key, on_query))

    def watch_links(self) -> None:
        """Follow the links of other sessions to this one as Zenoh reports them opening and
        closing (those open now first), for `linked`."""
        links, lock = self._links, self._links_lock

        def on_link(event: Any) -> None:
            link = event.link
            zid, remote = str(link.zid), str(link.dst)
            if link.auth_identifier:            # a TLS link: the CN of the remote certificate
                remote += f" (certificate {link.auth_identifier})"
            with lock:
                if event.kind == zenoh.SampleKind.PUT:
                    links.setdefault(zid, set()).add(remote)
                elif remote in links.get(zid, ()):
                    links[zid].discard(remote)
                    if not links[zid]:
                        del links[zid]

        self._entities.append(
            self.session.info.declare_link_events_listener(on_link, history=True))

    def linked(self, zid: str) -> list[str]:
        """The remote ends of the links of session `zid` to this one now (`tcp/10.0.0.1:
        51624`, `tls/10.0.0.1:51624 (certificate orchestrator)`; empty: none, or not
        `watch_links`). A link's zid is the remote session's own (Zenoh's handshake); a
        query's source info is only what the querier says."""
        with self._links_lock:
            return sorted(self._links.get(zid, ()))

    def query(self, key: str, payload: bytes = b"", timeout: float = 2.0,
              named: bool = False) -> list[bytes]:
        """The replies to one query (those that came within `timeout` [s]). `named`: its
        source info names this session (its zid), for a queryable that counts per asker."""
        source = None
        if named:
            self._queries_sent += 1
            source = zenoh.SourceInfo(self.session.id, self._queries_sent)
        replies = self.session.get(key, payload=payload, timeout=timeout, source_info=source)
        return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]

    def token_alive(self, key: str, timeout: float = 0.5) -> bool:
        """Whether a liveliness token on `key` is up now. A process that rebuilt its session
        (a thawed robot) declares its token anew, and the old session's token may be reported
        gone after the new one came: ask before believing a disappearance."""
        replies = self.session.liveliness().get(key, timeout=timeout)
        return any(r.ok is not None for r in replies)

    def declare_token(self, key: str) -> None:
        self._entities.append(self.session.liveliness().declare_token(key))

    def watch_liveliness(self, key: str) -> None:
        # a direct session's handler gets liveliness changes from the loop (`run_locked`),
        # which may ask Zenoh about them first: a handler must not wait on Zenoh
        deliver = self.inbox.put      # (no handler, even on a direct session: see above)

        def on_change(sample: zenoh.Sample) -> None:
            deliver(LivelinessChange(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

        self._entities.append(
            self.session.liveliness().declare_subscriber(key, on_change, history=True))

    def now(self) -> float:
        """Wall time on the orchestrator's clock [s] (message `sent` times, the start)."""
        return time.time() - self.clock_offset_s

    def wake(self) -> None:
        """Have a `poll` that waits now (or the next one) return None at once, as on a
        timeout: for a thread that has done what the polling thread waits for (a lockstep
        step's last command, taken where Zenoh delivered it)."""
        self.inbox.put(None)

    def requeue(self, item: Sample | LivelinessChange) -> None:
        """Back into the inbox, for the loop (an item a handler is not the one to take)."""
        self.inbox.put(item)

    def poll(self, timeout: float) -> Sample | LivelinessChange | None:
        try:
            return self.inbox.get(timeout=timeout) if timeout > 0 else self.inbox.get_nowait()
        except queue.Empty:
            return None

    def decode(self, sample: Sample, expected: type, sender: str | None) -> Message | None:
        """Decode and count; a rejected sample is counted by reason and dropped."""
        self.received[sample.key] += 1        # as count_received (a call less per message)
        assert self.codec is not None, "a session outside a run takes no run messages"
        msg = self.codec.decode(sample.payload, expected, sender, sample.key)
        if type(msg) is Rejected:
            self.reject(sample.key, msg.reason)
            return None
        return msg

    def count_received(self, key: str) -> None:
        """Count a sample taken from the inbox (`decode` does; so does a receiver that refuses
        one before decoding it)."""
        self.received[key] += 1

    def reject(self, key: str, reason: str) -> None:
        """Count a decoded sample that the receiver refuses (out of range, stale, ...)."""
        self.rejected[key][reason] += 1

    def verdict(self, payload: bytes, expected: type, sender: str | None,
                where: str) -> str | None:
        """The decoder's reason to reject these bytes as received on key expression `where`,
        None if it accepts them (uncounted)."""
        assert self.codec is not None, "a session outside a run takes no run messages"
        out = self.codec.decode(payload, expected, sender, where)
        return out.reason if isinstance(out, Rejected) else None

    def carry_counters_from(self, old: "Transport") -> None:
        """Go on counting where a closed session of the same process left off."""
        self.sent, self.received, self.rejected = old.sent, old.received, old.rejected

    def counters(self) -> dict[str, Any]:
        return {"sent": dict(self.sent), "received": dict(self.received),
                "rejected": {k: dict(v) for k, v in self.rejected.items()}}


def add_transport_args(parser: argparse.ArgumentParser) -> None:
    """The Zenoh flags every fleet process takes."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to connect to (repeatable)")
    group.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                       help="a Zenoh JSON5/JSON/YAML config to start from (endpoints from "
                            "--listen/--connect are set on top of it)")
    secure = parser.add_argument_group("secure run (mutual TLS to a router, no --listen)")
    secure.add_argument("--tls-ca", type=Path, default=None, metavar="FILE",
                        help="the fleet CA's certificate (PEM)")
    secure.add_argument("--tls-cert", type=Path, default=None, metavar="FILE",
                        help="this process's certificate (PEM; its CN is its identity)")
    secure.add_argument("--tls-key", type=Path, default=None, metavar="FILE",
                        help="this process's private key (PEM, mode 0600)")


def tls_from_args(args: argparse.Namespace) -> Tls | None:
    """The TLS files the flags name (all three or none), checked before anything connects:
    a missing or unreadable file, or a key others may read, is a TlsFilesError naming it."""
    given = [getattr(args, f"tls_{n}", None) for n in ("ca", "cert", "key")]
    if not any(given):
        return None
    if not all(given):
        raise TlsFilesError("--tls-ca, --tls-cert and --tls-key go together")
    tls = Tls(*given)
    tls.check()
    return tls


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    return session_config(args.listen, args.connect, user_config=args.zenoh_config,
                          tls=tls_from_args(args))
