"""Wire messages: frozen msgspec Structs, one msgpack codec, strict decoding, authenticated.

Every message is a msgpack map carrying `version` (wire schema version), `type`, `sender`, `seq`
(the sender's sequence number on that key) and `sent` (sender wall clock [s], for ages), plus
its own fields, followed by a 16-byte authentication tag and a CRC-32:

    body | tag = BLAKE2b-128(where | 0x00 | body, key=run key) | crc = CRC-32(body | tag)

where `where` is the key expression the message is put on (UTF-8), so that a message is valid
on that key only: a sensing captured on `robot/r1/sense` and put again on `robot/r2/sense` is
rejected as `auth`, as a forgery is (the key names the recipient of a sensing, the sender of a
state or a command). The CRC is big-endian.

`decode` checks everything (checksum, tag, version, type, the exact set of keys, each value's
type, vector sizes, finite floats, the sender matching the key) and returns a `Rejected` with
the reason instead of raising, so a malformed or forged sample is counted, never crashes a loop.

How. The messages are msgspec Structs and one msgspec decoder, made for the union of them all
(tagged by `type`), validates while it parses, in C: the type tag (a union needs it, so it is
never optional), `forbid_unknown_fields` and required fields (the exact key set), each value's
type (an int is no float's bool, a bool no int; an int is accepted for a float and made one), the sizes of vectors (`tuple[F, F]`) and the lengths of lists and strings
(`msgspec.Meta`). Finite floats are a range too: `F` is a float within +-DBL_MAX, which NaN and
the infinities are not (a NaN fails every comparison). What is left for Python afterwards is
cheap: the type is the one the key expects, the map has exactly as many entries as the type
has keys (`version` is the only field with a default, so that is how its absence shows) and the
sender is the one the key names. Only a rejected sample takes the slow path (`_why`), which
parses it again to name the first reason in a fixed order (version, type, then the fields). The order of a map's entries is not part of the wire format.

Why both trailers. The tag is authentication: only a process that holds the run's key (a random
32-byte secret the orchestrator makes for each run and hands to its children through a pipe,
never on a command line or in a file) can make a message the run accepts; anything else, e.g. a
correctly encoded message from another process on the machine, is rejected as `auth`. The
CRC-32 is integrity in transit: a bit flip inside a float still decodes to a valid, wrong
number, which no field check can see; CRC-32 detects every error of up to 3 bits in messages
this size (Hamming distance 4 below 11 KB) and any other with probability 1 - 2^-32, and it
tells a corrupted message (`checksum`) from a forged one (`auth`). bench/codec.py prints what
each costs per message type. The key authenticates the run, not a process: every process of
the run holds it (per-process identity needs TLS certificates and the routers' access rules on
top). Bound to its key, a message cannot be moved; it can still be put again on its own key,
where the receivers' admission takes each (step, round) of a key once (`duplicate`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import sys
import zlib
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal, Union

import msgspec

WIRE_VERSION = 5
"""5: the tag covers the key expression (a message is valid on its own key only), and a
control message carries a step (where a `hold` takes effect); 4: a sensing names the robots counted out of its step (`lost`), not every robot taking part,
so that it does not grow with the fleet; 3: authentication tag before the CRC-32 (2: CRC-32 only;
1: no trailer)."""
KEY_BYTES = 32
"""Length of a run key [bytes]."""
TAG_BYTES = 16
CRC_BYTES = 4
_MAX_TEXT = 64 << 20
_MAX_LIST = 1 << 16

F = Annotated[float, msgspec.Meta(ge=-sys.float_info.max, le=sys.float_info.max)]
"""A finite float64 (NaN and +-inf are outside the range, and rejected as `non_finite`)."""
Vec2 = tuple[F, F]
Vec3 = tuple[F, F, F]
Floats = Annotated[list[F], msgspec.Meta(max_length=_MAX_LIST)]
Names = Annotated[list[Annotated[str, msgspec.Meta(max_length=64)]],
                  msgspec.Meta(max_length=_MAX_LIST)]
Text = Annotated[str, msgspec.Meta(max_length=_MAX_TEXT)]


class _Wire(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True,
            tag_field="type", gc=False):
    """The fields every message has on the wire besides its own. `version` is keyword-only
    with a default so that the messages are still made positionally by their own fields; it is
    encoded like any field. gc=False: a message holds floats, strings and lists of them, never
    a reference back to itself, so the cycle collector need not track the many made per step."""

    version: Literal[5] = WIRE_VERSION


class Sense(_Wire, frozen=True, tag="sense"):
    """world -> robot: what the robot's odometry and obstacle sensor report at `step`."""

    TYPE: ClassVar[str] = "sense"
    sender: Text
    seq: int
    sent: F
    step: int
    t: F
    """Sim time t_k [s]"""
    pose: Vec3
    """Wheel-axis x, y [m], heading [rad], world frame"""
    obstacle: Vec2
    """Control point -> nearest obstacle point, robot frame [m]"""
    inside: bool
    sigma: F
    """Security distance of the sensed obstacle [m]"""
    valid: bool
    lost: Names
    """The robots the world counts out of this step (lost: their neighbours leave them out);
    every other robot of the scenario takes part. Usually empty: a list of the robots taking
    part would make the world's sensings of a step grow as the square of the fleet."""


class State(_Wire, frozen=True, tag="state"):
    """robot -> neighbours: its virtual agent and velocity for (step, round)."""

    TYPE: ClassVar[str] = "state"
    sender: Text
    seq: int
    sent: F
    step: int
    round: int
    alpha_v: Vec2
    """Virtual agent alpha - z at step k [m]"""
    alpha_dot: Vec2
    """Control-point velocity: step k-1's (delayed) or round r-1's (exact) [m/s]"""
    h: F


class Command(_Wire, frozen=True, tag="cmd"):
    """robot -> world: the command computed for (step, round)."""

    TYPE: ClassVar[str] = "cmd"
    sender: Text
    seq: int
    sent: F
    step: int
    round: int
    v: F
    """[m/s]"""
    omega: F
    """[rad/s]"""
    alpha_dot: Vec2
    """[m/s]"""
    tau: F
    h: F
    reference: Vec2
    """m(t_k) as the robot evaluated it [m] (meaningful from the leader)"""
    link_age_ms: Floats
    """Per neighbour (scenario order): recent age of its state messages [ms] (moving average)"""
    link_stale: Floats
    """Per neighbour: recent fraction of steps computed without its current state"""


class Frame(_Wire, frozen=True, tag="frame"):
    """world -> dashboard: one step of the whole fleet (flattened arrays, robot order)."""

    TYPE: ClassVar[str] = "frame"
    sender: Text
    seq: int
    sent: F
    step: int
    t: F
    pose: Floats
    """[N*3] x, y [m], theta [rad]"""
    alpha_v: Floats
    """[N*2] [m]"""
    cmd: Floats
    """[N*2] v [m/s], omega [rad/s]"""
    h: Floats
    clearance: Floats
    """[N] [m]"""
    reference: Vec2
    edge_age_ms: Floats
    """[E] per graph edge (scenario order): the worse direction's state age [ms]"""
    edge_stale: Floats
    """[E] per graph edge: the worse direction's stale fraction"""
    command_rate_hz: Floats
    """[N] commands received from each robot over the last second of wall time [1/s]"""
    lost: Names
    """The robots the run goes on without (killed or frozen) at this step"""


class Round(_Wire, frozen=True, tag="round"):
    """world -> robots (exact neighbour velocities): run exchange round `round` of `step`."""

    TYPE: ClassVar[str] = "round"
    sender: Text
    seq: int
    sent: F
    step: int
    round: int


class Control(_Wire, frozen=True, tag="control"):
    """orchestrator -> all: `start`, `stop`, or (lockstep, the world acts on them) `hold` the
    run before step `step` (-1: the next step) and `release` it; `step` is -1 where it does not
    apply."""

    TYPE: ClassVar[str] = "control"
    sender: Text
    seq: int
    sent: F
    command: Text
    step: int


class Progress(_Wire, frozen=True, tag="progress"):
    """world -> orchestrator: how far the run is; `status` running | done | error (process
    faults are asked for with `NemesisOp`, on a key of their own)."""

    TYPE: ClassVar[str] = "progress"
    sender: Text
    seq: int
    sent: F
    step: int
    steps: int
    status: Text
    detail: Text


class NemesisOp(_Wire, frozen=True, tag="nemesis"):
    """world -> orchestrator: carry out the scenario's process event number `event` (its index
    in `process_events`): `action` on `robot`, due at `step`. The orchestrator's nemesis obeys
    only a request that names a scheduled event exactly (index, action, robot and step), once."""

    TYPE: ClassVar[str] = "nemesis"
    sender: Text
    seq: int
    sent: F
    step: int
    event: int
    action: Text
    """kill | restart | freeze | thaw"""
    robot: Text


class Stats(_Wire, frozen=True, tag="stats"):
    """any process -> orchestrator, at the end: counters as a JSON text."""

    TYPE: ClassVar[str] = "stats"
    sender: Text
    seq: int
    sent: F
    body: Text


class Params(_Wire, frozen=True, tag="params"):
    """orchestrator -> a process a host started: its part of the resolved scenario (JSON)."""

    TYPE: ClassVar[str] = "params"
    sender: Text
    seq: int
    sent: F
    process: Text
    body: Text


Message = Union[Sense, State, Command, Frame, Round, Control, Progress, NemesisOp, Stats, Params]
MESSAGE_TYPES: dict[str, type] = {cls.TYPE: cls for cls in
                                  (Sense, State, Command, Frame, Round, Control, Progress,
                                   NemesisOp, Stats, Params)}
assert _Wire.__annotations__["version"] == f"Literal[{WIRE_VERSION}]"

_ENTRIES = {cls: len(cls.__struct_fields__) + 1 for cls in MESSAGE_TYPES.values()}
"""Map entries of a well-formed message: its fields (with `version`) and the `type` tag."""

for _cls in MESSAGE_TYPES.values():
    # `dataclasses.replace(msg, field=...)` is how the robot's delay line and the receiving stage
    # make a changed copy of a message, as they did when messages were dataclasses: it needs
    # only `__dataclass_fields__` (names, all init fields), which a plain dataclass with the same
    # field names lends. Its result is made by the Struct's own constructor, as any message.
    _cls.__dataclass_fields__ = dataclasses.make_dataclass(
        _cls.__name__, [(name, Any) for name in _cls.__struct_fields__]).__dataclass_fields__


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


def _plain_float(value: Any) -> float:
    """Encode a float subclass (numpy.float64 out of an array) as the float it is, exactly as
    msgpack did; anything else msgspec cannot encode stays an error."""
    if isinstance(value, float):
        return float(value)
    raise TypeError(f"cannot encode {type(value).__name__} in a message")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_plain_float)
"""msgspec writes every float as float64, so values round-trip bit for bit."""
_DECODER = msgspec.msgpack.Decoder(Message)


MAC_STATES_KEPT = 1024
"""How many key expressions a codec keeps a MAC state for (a process's own few, and then some:
a dashboard or orchestrator decodes on wildcard keys whose suffix the sender chooses)."""


class RunCodec:
    """Encode and decode with one run's key (the keyed BLAKE2b state is made once: copying it
    is cheaper than setting the key up for every message). The hot path of every process."""

    def __init__(self, key: bytes) -> None:
        self.key = check_key(key)
        self._mac = hashlib.blake2b(key=key, digest_size=TAG_BYTES)
        self._keyed: dict[str, Any] = {}
        """Key expression -> the keyed state with `where` and its separator taken in: a
        process sends and takes on a few keys, so each message copies one state and feeds
        it only its body."""

    def _mac_on(self, where: str) -> Any:
        """A fresh MAC state for a message on `where` (its body still to come)."""
        state = self._keyed.get(where)
        if state is None:
            if len(self._keyed) >= MAC_STATES_KEPT:     # keys chosen by senders: bounded
                self._keyed.clear()
            state = self._keyed[where] = self._mac.copy()
            state.update(where.encode() + b"\0")
        return state.copy()

    def tag(self, body: bytes, where: str) -> bytes:
        """The tag of `body` on key expression `where`."""
        mac = self._mac_on(where)
        mac.update(body)
        return mac.digest()

    def seal(self, body: bytes, where: str) -> bytes:
        """Append the authentication tag (for key expression `where`) and the CRC-32 trailer
        to an encoded map."""
        signed = body + self.tag(body, where)
        return signed + zlib.crc32(signed).to_bytes(CRC_BYTES, "big")

    def encode(self, msg: Message, where: str) -> bytes:
        """The message as put on key expression `where` (valid there only)."""
        return self.seal(_ENCODER.encode(msg), where)

    def decode(self, payload: bytes, expected: type, sender: str | None,
               where: str) -> Message | Rejected:
        """Decode one sample strictly, as received on key expression `where`. `sender`, when
        given, is the id the key says it is from. (Written out rather than in helpers: each
        call costs, most of all with the caches cold, as a process woken among many others
        finds them.)"""
        if type(payload) is not bytes:
            payload = bytes(payload)
        if len(payload) < TAG_BYTES + CRC_BYTES + 1:
            return Rejected("malformed", f"{len(payload)} bytes: too short for a message")
        signed = payload[:-CRC_BYTES]
        if zlib.crc32(signed) != int.from_bytes(payload[-CRC_BYTES:], "big"):
            return Rejected("checksum", "CRC-32 mismatch (corrupted in transit)")
        body = signed[:-TAG_BYTES]
        mac = self._keyed.get(where)
        mac = mac.copy() if mac is not None else self._mac_on(where)
        mac.update(body)
        if not hmac.compare_digest(mac.digest(), signed[-TAG_BYTES:]):
            return Rejected("auth", "authentication tag mismatch (not made with this run's key "
                            "for this key expression)")
        try:
            msg = _DECODER.decode(body)
        except (msgspec.ValidationError, msgspec.DecodeError) as err:
            return Rejected(*_why(body, expected, err))
        if type(msg) is not expected:
            return Rejected("type", f"message type {msg.TYPE!r}, expected {expected.TYPE!r}")
        if not body.startswith(_HEADERS[expected]) and _entries(body) != _ENTRIES[expected]:
            # a key missing that has a default (only `version`), or one repeated (the header
            # compared first is the shortest form; another writer's longer one is counted)
            return Rejected(*_why(body, expected, None))
        if sender is not None and msg.sender != sender:
            return Rejected("sender",
                            f"sender {msg.sender!r} does not match the key ({sender!r})")
        return msg


_CODECS: dict[bytes, RunCodec] = {}
"""Per run key, for the functions below (a process holds one key, tests a few)."""


def codec_for(key: bytes) -> RunCodec:
    codec = _CODECS.get(key)
    if codec is None:
        if len(_CODECS) > 16:
            _CODECS.clear()
        codec = _CODECS[key] = RunCodec(key)
    return codec


def tag(body: bytes, key: bytes, where: str) -> bytes:
    return codec_for(key).tag(body, where)


def seal(body: bytes, key: bytes, where: str) -> bytes:
    """Append the authentication tag (for key expression `where`) and the CRC-32 trailer to an
    encoded map."""
    return codec_for(key).seal(body, where)


def encode(msg: Message, key: bytes, where: str) -> bytes:
    """`msg` made with run key `key`, valid on key expression `where` only."""
    return codec_for(key).encode(msg, where)


def _entries(body: bytes) -> int:
    """The entry count of the map `body` starts with (the decoder has checked it is a map)."""
    head = body[0]
    if head & 0xF0 == 0x80:
        return head & 0x0F
    size = 2 if head == 0xDE else 4
    return int.from_bytes(body[1:1 + size], "big")


_HEADERS = {cls: bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big")
            for cls, n in _ENTRIES.items()}
"""How a well-formed message of each type starts: the msgpack map header of its entry count
in the shortest form (msgspec's and msgpack's)."""


def _why(body: bytes, expected: type, err: Exception | None) -> tuple[str, str]:
    """The reason a body the fast path refused is rejected, in the order version, type, then
    the fields (msgspec stops at the first problem in map order, which an old sender's message
    may have anywhere). Only rejected samples come here."""
    try:
        raw = msgspec.msgpack.decode(body)
    except msgspec.DecodeError as bad:
        return "malformed", f"not msgpack: {bad}"
    if not isinstance(raw, dict):
        return "malformed", "not a map"
    if not all(isinstance(k, str) for k in raw):
        return "malformed", "a map key that is not a string"
    if raw.get("version") != WIRE_VERSION:
        return "version", f"wire version {raw.get('version')!r}, expected {WIRE_VERSION}"
    if raw.get("type") != expected.TYPE:
        return "type", f"message type {raw.get('type')!r}, expected {expected.TYPE!r}"
    if err is None:
        return "shape", f"{_entries(body)} map entries for {len(raw)} keys (a key repeated)"
    text = str(err)
    at = text.rpartition(" - at `")[2].rstrip("`") if " - at `" in text else "$"
    if "field `" in text or text.startswith("Expected `array`"):
        return "shape", text           # a key missing or unknown; a vector's size, a list's
    if text.startswith(("Expected `float` >=", "Expected `float` <=")):
        return "non_finite", text      # F's range is the finite floats
    if "[" in at and text.startswith("Expected `str`"):
        return "shape", text           # an item of a list of names, as the old checks had it
    return "type", text


def decode(payload: bytes, expected: type, sender: str | None, key: bytes,
           where: str) -> Message | Rejected:
    """Decode one sample strictly (`RunCodec.decode`); `key` is the run key the tag must have
    been made with, `where` the key expression it came on."""
    return codec_for(key).decode(payload, expected, sender, where)
