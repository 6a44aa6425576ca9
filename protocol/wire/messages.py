"""Wire messages: frozen dataclasses, one msgpack codec, strict decoding, authenticated.

Every message is a msgpack map carrying `version` (wire schema version), `type`, `sender`, `seq`
(the sender's sequence number on that key) and `sent` (sender wall clock [s], for ages), plus
its own fields, followed by a 16-byte authentication tag and a CRC-32:

    body | tag = BLAKE2b-128(body, key=run key) | crc = CRC-32(body | tag), big-endian

`decode` checks everything (checksum, tag, version, type, the exact set of keys, each value's
type, vector sizes, finite floats, the sender matching the key) and returns a `Rejected` with
the reason instead of raising, so a malformed or forged sample is counted, never crashes a loop.

Why both. The tag is authentication: only a process that holds the run's key (a random 32-byte
secret the orchestrator makes for each run and hands to its children through a pipe, never on a
command line or in a file) can make a message the run accepts; anything else, e.g. a
correctly encoded message from another process on the machine, is rejected as `auth`. The
CRC-32 is integrity in transit: a bit flip inside a float still decodes to a valid, wrong
number, which no field check can see; CRC-32 detects every error of up to 3 bits in messages
this size (Hamming distance 4 below 11 KB) and any other with probability 1 - 2^-32, and it
tells a corrupted message (`checksum`) from a forged one (`auth`). Costs per message on a
2-core machine: CRC-32 ~0.1 us, keyed BLAKE2b ~0.7 us, against ~60 us that Zenoh itself takes.
The key authenticates the run, not a process: every process of the run holds it (per-process
identity needs TLS certificates and the routers' access rules on top).
"""

from __future__ import annotations

import hashlib
import hmac
import math
import zlib
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Union

import msgpack

WIRE_VERSION = 3
"""3: authentication tag before the CRC-32 (2: CRC-32 only; 1: no trailer)."""
KEY_BYTES = 32
"""Length of a run key [bytes]."""
TAG_BYTES = 16
CRC_BYTES = 4


@dataclass(frozen=True)
class Sense:
    """world -> robot: what the robot's odometry and obstacle sensor report at `step`."""

    TYPE: ClassVar[str] = "sense"
    sender: str
    seq: int
    sent: float
    step: int
    t: float
    """Sim time t_k [s]"""
    pose: tuple[float, float, float]
    """Wheel-axis x, y [m], heading [rad], world frame"""
    obstacle: tuple[float, float]
    """Control point -> nearest obstacle point, robot frame [m]"""
    inside: bool
    sigma: float
    """Security distance of the sensed obstacle [m]"""
    valid: bool
    live: list[str]
    """The robots taking part in this step (a lost robot's neighbours leave it out)"""


@dataclass(frozen=True)
class State:
    """robot -> neighbours: its virtual agent and velocity for (step, round)."""

    TYPE: ClassVar[str] = "state"
    sender: str
    seq: int
    sent: float
    step: int
    round: int
    alpha_v: tuple[float, float]
    """Virtual agent alpha - z at step k [m]"""
    alpha_dot: tuple[float, float]
    """Control-point velocity: step k-1's (delayed) or round r-1's (exact) [m/s]"""
    h: float


@dataclass(frozen=True)
class Command:
    """robot -> world: the command computed for (step, round)."""

    TYPE: ClassVar[str] = "cmd"
    sender: str
    seq: int
    sent: float
    step: int
    round: int
    v: float
    """[m/s]"""
    omega: float
    """[rad/s]"""
    alpha_dot: tuple[float, float]
    """[m/s]"""
    tau: float
    h: float
    reference: tuple[float, float]
    """m(t_k) as the robot evaluated it [m] (meaningful from the leader)"""
    link_age_ms: list[float]
    """Per neighbour (scenario order): recent age of its state messages [ms] (moving average)"""
    link_stale: list[float]
    """Per neighbour: recent fraction of steps computed without its current state"""


@dataclass(frozen=True)
class Frame:
    """world -> dashboard: one step of the whole fleet (flattened arrays, robot order)."""

    TYPE: ClassVar[str] = "frame"
    sender: str
    seq: int
    sent: float
    step: int
    t: float
    pose: list[float]
    """[N*3] x, y [m], theta [rad]"""
    alpha_v: list[float]
    """[N*2] [m]"""
    cmd: list[float]
    """[N*2] v [m/s], omega [rad/s]"""
    h: list[float]
    clearance: list[float]
    """[N] [m]"""
    reference: tuple[float, float]
    edge_age_ms: list[float]
    """[E] per graph edge (scenario order): the worse direction's state age [ms]"""
    edge_stale: list[float]
    """[E] per graph edge: the worse direction's stale fraction"""
    command_rate_hz: list[float]
    """[N] commands received per second over the last second"""
    lost: list[str]
    """The robots the run goes on without (killed or frozen) at this step"""
    """[N] commands received from each robot over the last second of wall time [1/s]"""


@dataclass(frozen=True)
class Round:
    """world -> robots (exact neighbour velocities): run exchange round `round` of `step`."""

    TYPE: ClassVar[str] = "round"
    sender: str
    seq: int
    sent: float
    step: int
    round: int


@dataclass(frozen=True)
class Control:
    """orchestrator -> all: `start` or `stop`."""

    TYPE: ClassVar[str] = "control"
    sender: str
    seq: int
    sent: float
    command: str


@dataclass(frozen=True)
class Progress:
    """world -> orchestrator: how far the run is; `status` running | done | error (process
    faults are asked for with `NemesisOp`, on a key of their own)."""

    TYPE: ClassVar[str] = "progress"
    sender: str
    seq: int
    sent: float
    step: int
    steps: int
    status: str
    detail: str


@dataclass(frozen=True)
class NemesisOp:
    """world -> orchestrator: carry out the scenario's process event number `event` (its index
    in `process_events`): `action` on `robot`, due at `step`. The orchestrator's nemesis obeys
    only a request that names a scheduled event exactly (index, action, robot and step), once."""

    TYPE: ClassVar[str] = "nemesis"
    sender: str
    seq: int
    sent: float
    step: int
    event: int
    action: str
    """kill | restart | freeze | thaw"""
    robot: str


@dataclass(frozen=True)
class Stats:
    """any process -> orchestrator, at the end: counters as a JSON text."""

    TYPE: ClassVar[str] = "stats"
    sender: str
    seq: int
    sent: float
    body: str


@dataclass(frozen=True)
class Params:
    """orchestrator -> a process a host started: its part of the resolved scenario (JSON)."""

    TYPE: ClassVar[str] = "params"
    sender: str
    seq: int
    sent: float
    process: str
    body: str


Message = Union[Sense, State, Command, Frame, Round, Control, Progress, NemesisOp, Stats, Params]
MESSAGE_TYPES: dict[str, type] = {cls.TYPE: cls for cls in
                                  (Sense, State, Command, Frame, Round, Control, Progress,
                                   NemesisOp, Stats, Params)}
_MAX_TEXT = 64 << 20
_MAX_LIST = 1 << 16


@dataclass(frozen=True)
class Rejected:
    """A sample that failed decoding, and why (`reason` is a short category for counters)."""

    reason: str
    detail: str


def new_run_key() -> bytes:
    """A fresh random key for one run."""
    import secrets
    return secrets.token_bytes(KEY_BYTES)


def check_key(key: bytes) -> bytes:
    if not isinstance(key, bytes) or len(key) != KEY_BYTES:
        raise ValueError(f"a run key is {KEY_BYTES} bytes")
    return key


def encode(msg: Message, key: bytes) -> bytes:
    body: dict[str, Any] = {"version": WIRE_VERSION, "type": msg.TYPE}
    for f in fields(msg):
        value = getattr(msg, f.name)
        body[f.name] = list(value) if isinstance(value, (tuple, list)) else value
    return seal(msgpack.packb(body, use_bin_type=True), key)


def tag(body: bytes, key: bytes) -> bytes:
    return hashlib.blake2b(body, key=key, digest_size=TAG_BYTES).digest()


def seal(body: bytes, key: bytes) -> bytes:
    """Append the authentication tag and the CRC-32 trailer to an encoded map."""
    signed = body + tag(body, key)
    return signed + zlib.crc32(signed).to_bytes(CRC_BYTES, "big")


def _check(name: str, annotation: str, value: Any) -> Any:
    if annotation == "float":
        if isinstance(value, bool) or not isinstance(value, (float, int)):
            raise _Bad("type", f"{name}: expected a float, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise _Bad("non_finite", f"{name}: {value}")
        return value
    if annotation == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise _Bad("type", f"{name}: expected an int, got {type(value).__name__}")
        return value
    if annotation == "bool":
        if not isinstance(value, bool):
            raise _Bad("type", f"{name}: expected a bool, got {type(value).__name__}")
        return value
    if annotation == "str":
        if not isinstance(value, str) or len(value) > _MAX_TEXT:
            raise _Bad("type", f"{name}: expected a string")
        return value
    if annotation == "list[str]":
        if not isinstance(value, (list, tuple)) or len(value) > _MAX_LIST or not all(
                isinstance(x, str) and len(x) <= 64 for x in value):
            raise _Bad("shape", f"{name}: expected a list of short strings")
        return list(value)
    if annotation == "list[float]":
        if not isinstance(value, (list, tuple)) or len(value) > _MAX_LIST:
            raise _Bad("shape", f"{name}: expected a list of at most {_MAX_LIST} floats")
        return [_check(f"{name}[{i}]", "float", x) for i, x in enumerate(value)]
    if annotation.startswith("tuple[float"):
        size = annotation.count("float")
        if not isinstance(value, (list, tuple)) or len(value) != size:
            raise _Bad("shape", f"{name}: expected {size} floats")
        return tuple(_check(f"{name}[{i}]", "float", x) for i, x in enumerate(value))
    raise AssertionError(f"unsupported field annotation {annotation}")


class _Bad(Exception):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


def decode(payload: bytes, expected: type, sender: str | None, key: bytes) -> Message | Rejected:
    """Decode one sample strictly. `sender`, when given, is the id the key says it is from;
    `key` is the run key the tag must have been made with."""
    try:
        if len(payload) < TAG_BYTES + CRC_BYTES + 1:
            raise _Bad("malformed", f"{len(payload)} bytes: too short for a message")
        signed, trailer = payload[:-CRC_BYTES], payload[-CRC_BYTES:]
        if zlib.crc32(signed).to_bytes(CRC_BYTES, "big") != trailer:
            raise _Bad("checksum", "CRC-32 mismatch (corrupted in transit)")
        payload, received_tag = signed[:-TAG_BYTES], signed[-TAG_BYTES:]
        if not hmac.compare_digest(tag(payload, key), received_tag):
            raise _Bad("auth", "authentication tag mismatch (not made with this run's key)")
        try:
            body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
        except (ValueError, TypeError, msgpack.UnpackException) as err:
            # msgpack raises ExtraData, FormatError, StackError (ValueError subclasses) or
            # TypeError (unhashable map keys) on garbage
            raise _Bad("malformed", f"not msgpack: {type(err).__name__}: {err}") from None
        if not isinstance(body, dict):
            raise _Bad("malformed", "not a map")
        if body.get("version") != WIRE_VERSION:
            raise _Bad("version", f"wire version {body.get('version')!r}, expected {WIRE_VERSION}")
        if body.get("type") != expected.TYPE:
            raise _Bad("type", f"message type {body.get('type')!r}, expected {expected.TYPE!r}")
        names = {f.name for f in fields(expected)}
        keys = set(body) - {"version", "type"}
        if keys != names:
            missing, extra = sorted(names - keys), sorted(map(str, keys - names))
            raise _Bad("shape", f"fields: missing {missing}, unexpected {extra}")
        values = {f.name: _check(f.name, str(f.type), body[f.name]) for f in fields(expected)}
        if sender is not None and values["sender"] != sender:
            raise _Bad("sender", f"sender {values['sender']!r} does not match the key ({sender!r})")
        return expected(**values)
    except _Bad as bad:
        return Rejected(bad.reason, bad.detail)
