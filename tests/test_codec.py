"""The msgspec codec's own edges: what the Structs leave to the checks after decoding, exact
float round trips, the old encoder's key order, and copies made with dataclasses.replace."""

from __future__ import annotations

import dataclasses
import math
import struct
import sys

import msgpack
import numpy as np
import pytest

from protocol.wire.messages import (WIRE_VERSION, Command, Frame, Rejected, Sense, State,
                                    decode, encode, seal)

KEY = bytes(range(32))
WHERE = "fleet/test-run/robot/r2/state"
"""The key expression these messages are made for and taken on (the tag covers it)."""
STATE = State("r2", 3, 1.5, 7, 2, (0.1, 0.2), (-0.3, 0.4), 0.5)
FRAME = Frame("world", 5, 1.5, 7, 0.175, [0.0, 1.0, 0.3], [0.1, 0.2], [0.3, -0.1], [0.5],
              [0.2], (1.0, 2.0), [], [], [40.0], ["r2"])


def _body(msg) -> dict:
    return msgpack.unpackb(encode(msg, KEY, WHERE)[:-20], raw=False)


def _reason(payload: bytes, expected=State, sender="r2") -> str:
    out = decode(payload, expected, sender, KEY, WHERE)
    assert isinstance(out, Rejected), out
    return out.reason


def test_a_missing_version_or_type_is_named() -> None:
    """`version` has a default in the Struct (so messages are made positionally), so its
    absence is seen by the map's entry count; the type tag is required by the union."""
    for name, reason in (("version", "version"), ("type", "type")):
        body = _body(STATE)
        del body[name]
        assert _reason(seal(msgpack.packb(body), KEY, WHERE)) == reason


def test_a_repeated_key_is_a_shape_error() -> None:
    body = msgpack.packb(_body(STATE))
    n = body[0] & 0x0F
    repeated = bytes([0x80 | (n + 1)]) + body[1:] + msgpack.packb("h") + msgpack.packb(0.5)
    assert _reason(seal(repeated, KEY, WHERE)) == "shape"


def test_a_longer_map_header_is_counted_not_refused() -> None:
    body = msgpack.packb(_body(STATE))
    long_form = b"\xde" + (body[0] & 0x0F).to_bytes(2, "big") + body[1:]
    assert decode(seal(long_form, KEY, WHERE), State, "r2", KEY, WHERE) == STATE


def test_the_old_encoders_key_order_decodes() -> None:
    """The wire format did not change: the hand-written encoder wrote version and type first."""
    body = {"version": WIRE_VERSION, "type": "state", **{
        k: v for k, v in _body(STATE).items() if k not in ("version", "type")}}
    assert decode(seal(msgpack.packb(body, use_bin_type=True), KEY, WHERE), State, "r2", KEY,
                  WHERE) == STATE


@pytest.mark.parametrize("value", [0.0, -0.0, 5e-324, sys.float_info.max, -sys.float_info.max,
                                   0.1 + 0.2, 1 / 3, math.pi * 1e300])
def test_floats_round_trip_bit_for_bit(value: float) -> None:
    out = decode(encode(State("r2", 1, value, 1, 1, (value, -value), (value, value), value),
                        KEY, WHERE), State, "r2", KEY, WHERE)
    assert not isinstance(out, Rejected), out
    for got in (out.sent, out.h, *out.alpha_v, *out.alpha_dot):
        assert struct.pack(">d", got) == struct.pack(">d", math.copysign(value, got))


def test_numpy_floats_encode_as_the_floats_they_are() -> None:
    x = np.float64(0.1) * 3
    out = decode(encode(State("r2", 1, 1.0, 1, 1, (x, x), (0.0, 0.0), x), KEY, WHERE), State,
                 "r2", KEY, WHERE)
    assert type(out.h) is float and out.h == float(x) and out.alpha_v == (float(x),) * 2
    with pytest.raises(TypeError):
        encode(State("r2", 1, 1.0, 1, 1, (0.0, 0.0), (0.0, 0.0), object()), KEY, WHERE)


def test_an_int_for_a_float_is_accepted_as_a_float() -> None:
    body = _body(STATE)
    body["h"] = 2
    out = decode(seal(msgpack.packb(body), KEY, WHERE), State, "r2", KEY, WHERE)
    assert out.h == 2.0 and type(out.h) is float


@pytest.mark.parametrize("field, value, reason", [
    ("link_age_ms", [1.0, math.nan], "non_finite"),
    ("link_stale", [-math.inf], "non_finite"),
    ("link_age_ms", [1.0] * ((1 << 16) + 1), "shape"),
    ("link_age_ms", ["1.0"], "type"),
    ("reference", [0.0, 1.0, 2.0], "shape"),
])
def test_list_fields_are_checked(field: str, value, reason: str) -> None:
    cmd = Command("r1", 9, 1.5, 7, 1, 0.2, -1.1, (0.3, 0.1), 0.25, 0.146, (4.0, 0.0), [0.2],
                  [0.0])
    body = _body(cmd)
    body[field] = value
    assert _reason(seal(msgpack.packb(body), KEY, WHERE), Command, "r1") == reason


def test_names_and_a_sixteen_key_frame() -> None:
    assert decode(encode(FRAME, KEY, WHERE), Frame, "world", KEY, WHERE) == FRAME
    body = _body(FRAME)
    body["lost"] = ["r" * 65]
    assert _reason(seal(msgpack.packb(body), KEY, WHERE), Frame, "world") == "shape"
    sense = Sense("world", 1, 1.5, 7, 0.175, (1.0, -2.0, 0.3), (0.25, -0.5), False, 0.6, True,
                  ["r1", 3])
    assert _reason(encode(sense, KEY, WHERE), Sense, "world") == "shape"


def test_dataclasses_replace_makes_a_changed_message_of_the_same_type() -> None:
    """The robot's delay line and the receiving stage copy messages with dataclasses.replace."""
    changed = dataclasses.replace(STATE, alpha_dot=(9.0, 9.0))
    assert type(changed) is State and changed.alpha_dot == (9.0, 9.0)
    assert dataclasses.replace(changed, alpha_dot=STATE.alpha_dot) == STATE
    assert decode(encode(changed, KEY, WHERE), State, "r2", KEY, WHERE) == changed
    with pytest.raises(AttributeError):
        STATE.h = 1.0                   # still frozen
