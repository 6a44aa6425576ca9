"""The requests a `fleet host` daemon answers, as typed records, and how one is read: bounded in
bytes before it is decoded, and decoded strictly, so that no request makes more than its size's
worth of objects.

A request is a msgpack map with `version`, `op` and the op's fields (the table in
`orchestrator.hosts.daemon`). It is read in three steps, each refusing with a `RequestError`:

1. by its length, before anything is copied or decoded (`Transport.serve_limited`): at most
   `max_request_bytes`, or on a secure host `max_rules_bytes` (a run's access rules, sent by
   `router`, grow with the fleet: about 2.3 KB a robot, 2.3 MB for 1000);
2. its `version` and `op` only: msgspec skips every other entry without building it (a few
   ms for a megabyte of nested maps); then the op's own bound, `max_request_bytes` for all but
   `router`;
3. the op's record, strictly: no unknown or missing field, every value of its type (a bool is
   no int), every string, list and map within its length. Nothing is of an open type: a
   process spec is a flat map of scalars and lists of strings (`ProcessSpec.from_wire` checks
   it further), a run's rules maps and lists of strings two levels deep, so a small request
   cannot expand into nested structures (a map of 10^6 empty maps is refused at the first).
"""

from __future__ import annotations

import re
from typing import Annotated, Any

import msgspec
from msgspec import Meta

from orchestrator.hosts.limits import HostLimits
from protocol.names import HOST_NAME_PATTERN
from protocol.wire.keys import RUN_ID_PATTERN
from protocol.wire.messages import KEY_BYTES

RPC_VERSION = 1


class RequestError(Exception):
    """A request this host refuses; the message says why."""


def _exactly(pattern: str) -> str:
    return rf"\A(?:{pattern})\Z"     # msgspec searches; `$` would take a trailing newline


RunId = Annotated[str, Meta(pattern=_exactly(RUN_ID_PATTERN.pattern))]
Name = Annotated[str, Meta(pattern=_exactly(HOST_NAME_PATTERN.pattern))]
Word = Annotated[str, Meta(max_length=32)]
Text = Annotated[str, Meta(max_length=1024)]
Texts = Annotated[list[Text], Meta(max_length=100_000)]
SpecWire = Annotated[dict[Word, Text | int | float | bool | None
                          | Annotated[list[Text], Meta(max_length=4096)]], Meta(max_length=64)]
"""A `ProcessSpec.to_wire()`: flat, its lists of endpoints."""
RuleEntry = Annotated[dict[Word, Text | Texts], Meta(max_length=16)]
Rules = Annotated[dict[Word, bool | Text | Annotated[list[RuleEntry], Meta(max_length=2_000_000)]],
                  Meta(max_length=16)]
"""Zenoh's `access_control` section: `enabled`, `default_permission` and lists of rules,
subjects and policies, each a map of strings and lists of strings."""


class _Request(msgspec.Struct, frozen=True, forbid_unknown_fields=True, tag_field="op"):
    version: int


class Hello(_Request, tag="hello"):
    pass


class Time(_Request, tag="time"):
    pass


class Reserve(_Request, tag="reserve"):
    run: RunId
    names: Annotated[list[Name], Meta(min_length=1, max_length=10_000)]


class Spawn(_Request, tag="spawn"):
    run: RunId
    spec: SpecWire
    key: Annotated[bytes, Meta(min_length=KEY_BYTES, max_length=KEY_BYTES)]


class Signal(_Request, tag="signal"):
    run: RunId
    name: Name
    signal: Word


class State(_Request, tag="state"):
    run: RunId
    name: Name


class Fetch(_Request, tag="fetch"):
    run: RunId
    name: Name
    what: Word


class CheckIdentities(_Request, tag="check_identities"):
    names: Annotated[list[Name], Meta(max_length=100_000)]


class Router(_Request, tag="router"):
    run: RunId
    rules: Rules
    connect: Annotated[list[Text], Meta(max_length=1000)]


class RouterStop(_Request, tag="router_stop"):
    run: RunId


class Teardown(_Request, tag="teardown"):
    run: RunId


Request = (Hello | Time | Reserve | Spawn | Signal | State | Fetch | CheckIdentities | Router
           | RouterStop | Teardown)
OPS: dict[str, type[Any]] = {cls.__struct_config__.tag: cls for cls in Request.__args__}
_DECODERS = {op: msgspec.msgpack.Decoder(cls) for op, cls in OPS.items()}


FIELDS = {"run": "run: not a run id", "names": "names: a list of process names",
          "name": "name: a process name", "key": "key: the run key",
          "spec": "spec: a process spec", "signal": "signal: a signal's name",
          "what": "what: a file's name", "connect": "connect: a list of tls/HOST:PORT endpoints",
          "rules": "rules: access rules that are enabled and deny by default"}
"""What each field must be, said first in the refusal of a request whose field is not."""


def op_of(request: Request) -> str:
    return str(type(request).__struct_config__.tag)


class _Envelope(msgspec.Struct):
    """What every request has; decoding into it skips the rest without building it (and
    these two are of closed types too: an op of a million maps is refused at its first)."""
    version: int | None = None
    op: Word | None = None


_ENVELOPE = msgspec.msgpack.Decoder(_Envelope)


def peek_op(payload: bytes | None) -> str | None:
    """The op a request names, if it is one of ours (for a refusal's log line)."""
    try:
        op = _ENVELOPE.decode(payload).op if payload is not None else None
    except (msgspec.DecodeError, RecursionError):
        return None
    return op if op in OPS else None


def read_request(payload: bytes | None, size: int, limits: HostLimits,
                 secure: bool) -> Request:
    """The typed request in `payload` (None: longer than `limits.largest_request(secure)`, not
    copied), read in the three steps of the module's docstring."""
    largest = limits.largest_request(secure)
    if payload is None or size > largest:
        raise RequestError(f"a request of {size} bytes: at most {largest} here")
    try:
        envelope = _ENVELOPE.decode(payload)
    except (msgspec.DecodeError, RecursionError) as err:
        raise RequestError(f"malformed request: {err}") from None
    if envelope.version != RPC_VERSION:
        raise RequestError(f"expected a request of version {RPC_VERSION}")
    op = envelope.op
    if op not in OPS:
        raise RequestError(f"unknown op {op!r}")
    bound = limits.max_rules_bytes if op == "router" and secure else limits.max_request_bytes
    if size > bound:
        raise RequestError(f"a {op} request of {size} bytes: at most {bound}")
    try:
        return _DECODERS[op].decode(payload)
    except (msgspec.DecodeError, RecursionError) as err:
        field = re.search(r"at `\$\.(\w+)", str(err))
        what = FIELDS.get(field[1]) if field is not None else None
        raise RequestError(f"malformed {op} request: "
                           + (f"{what} ({err})" if what else str(err))) from None
