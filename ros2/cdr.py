"""The wire bytes (CDR) of the four ROS 2 messages the world and `fleet ros2-sim` exchange every
robot-step, written and read with `struct` instead of rclpy's message classes.

Why: at 40 Hz a ROS 2 world handles one odometry and one command per robot and step. Built as
rclpy message objects (an `Odometry` carries two 36-double covariances, each set through a
numpy array) every one costs far more Python than its 30-odd numbers; as bytes it is one
`struct` call. rclpy publishes bytes as they are (`Publisher.publish(bytes)`) and hands a
`raw=True` subscription the bytes it received, so nothing else changes on the wire.

The format is what every ROS 2 middleware sends (classic CDR, little endian): a 4-byte
encapsulation header (0x00 0x01 for CDR little endian, then two option bytes), then the fields
in order, each aligned to its own size counted from the end of that header; a string is its
length (with the terminating NUL) as uint32, its bytes and a NUL. What is read may also be big
endian (encapsulation 0x00 0x00); what is written is little endian. Pure: no rclpy here; the
tests compare every function with rclpy's own `serialize_message` / `deserialize_message`.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

ENCAPSULATION_LE = b"\x00\x01\x00\x00"
"""CDR, little endian, no options: what rmw_fastrtps (and rmw_cyclonedds, rmw_zenoh) send."""
_ZERO_COVARIANCE = b"\x00" * (36 * 8)


def _layouts(order: str) -> dict[str, struct.Struct]:
    """The fields read and written, in a byte order (`<` little, `>` big endian)."""
    return {name: struct.Struct(order + code)
            for name, code in (("twist", "6d"), ("stamp", "iI"), ("pose", "7d"), ("length", "I"))}


_READ = {1: _layouts("<"), 0: _layouts(">")}
"""How bytes are read, by the encapsulation's second byte: 1 little endian (what every
publisher on a little-endian machine sends), 0 big endian."""
_POSE, _TWIST, _STAMP = (_READ[1][name] for name in ("pose", "twist", "stamp"))


class CdrError(ValueError):
    """Bytes that are not the message they were read as."""


def _string(text: str, offset: int) -> tuple[bytes, int]:
    """A CDR string starting at `offset` (from the end of the encapsulation header): its
    alignment padding, length, bytes and NUL, and the offset after it."""
    data = text.encode("utf-8") + b"\x00"
    pad = -offset % 4
    out = b"\x00" * pad + struct.pack("<I", len(data)) + data
    return out, offset + len(out)


def _pad(offset: int, to: int) -> bytes:
    return b"\x00" * (-offset % to)


def twist(v: float, omega: float) -> bytes:
    """A `geometry_msgs/Twist` of (v, omega): linear x and angular z, the rest zero."""
    return ENCAPSULATION_LE + _TWIST.pack(float(v), 0.0, 0.0, 0.0, 0.0, float(omega))


def twist_stamped(v: float, omega: float, stamp: tuple[int, int], frame: str) -> bytes:
    """A `geometry_msgs/TwistStamped` of (v, omega), stamped, in `frame`."""
    head = _STAMP.pack(*stamp)
    name, offset = _string(frame, len(head))
    return (ENCAPSULATION_LE + head + name + _pad(offset, 8)
            + _TWIST.pack(float(v), 0.0, 0.0, 0.0, 0.0, float(omega)))


def command_of(data: bytes, stamped: bool) -> tuple[float, float, tuple[int, int] | None]:
    """(v, omega, stamp or None) of a Twist's or a TwistStamped's bytes."""
    body, read = _body(data)
    offset, stamp = 0, None
    if stamped:
        stamp, offset = _read_stamp(body, read, offset)
        offset = _skip_string(body, read, offset)
        offset += -offset % 8
    values = _unpack(read["twist"], body, offset)
    return values[0], values[5], stamp


def odometry(x: float, y: float, qx: float, qy: float, qz: float, qw: float, v: float,
             omega: float, stamp: tuple[int, int], frame: str, child_frame: str) -> bytes:
    """A `nav_msgs/Odometry`: the pose (z 0) in `frame`, its twist (linear x, angular z) in
    `child_frame`, both covariances zero."""
    head = _STAMP.pack(*stamp)
    name, offset = _string(frame, len(head))
    child, offset = _string(child_frame, offset)
    pad = _pad(offset, 8)
    return (ENCAPSULATION_LE + head + name + child + pad
            + _POSE.pack(float(x), float(y), 0.0, float(qx), float(qy), float(qz), float(qw))
            + _ZERO_COVARIANCE
            + _TWIST.pack(float(v), 0.0, 0.0, 0.0, 0.0, float(omega))
            + _ZERO_COVARIANCE)


class OdometryFields(NamedTuple):
    """What the world reads of an Odometry: its pose, stamp, frame and reported velocity."""

    x: float
    y: float
    qx: float
    qy: float
    qz: float
    qw: float
    stamp: tuple[int, int]
    frame: str | None
    """The header's frame id (None: longer than `MAX_FRAME_BYTES`, no frame the fleet names)."""
    v: float
    """The twist's linear x: the forward speed the robot reports [m/s]."""
    omega: float
    """The twist's angular z [rad/s]."""


MAX_FRAME_BYTES = 256
"""A frame id longer than this is not decoded (a frame the scenario names is at most 128)."""


def odometry_of(data: bytes) -> OdometryFields:
    """The fields of an Odometry's bytes the world checks and uses (the z of its position is
    not the fleet's concern: a planar robot's odometry has it 0 or constant)."""
    body, read = _body(data)
    stamp, offset = _read_stamp(body, read, 0)
    frame, offset = _read_string(body, read, offset)
    offset = _skip_string(body, read, offset)
    offset += -offset % 8
    x, y, _z, qx, qy, qz, qw = _unpack(read["pose"], body, offset)
    twist_at = offset + _POSE.size + 36 * 8
    if len(body) < twist_at + _TWIST.size + 36 * 8:
        raise CdrError(f"an Odometry of {len(data)} bytes is too short")
    v, _vy, _vz, _wx, _wy, omega = _unpack(read["twist"], body, twist_at)
    return OdometryFields(x, y, qx, qy, qz, qw, stamp, frame, v, omega)


def pose_of(data: bytes) -> tuple[float, float, float, float, float, float, tuple[int, int]]:
    """(x, y, qx, qy, qz, qw, stamp) of an Odometry's bytes."""
    return odometry_of(data)[:7]


def _read_string(body: memoryview, read: dict[str, struct.Struct], offset: int
                 ) -> tuple[str | None, int]:
    """A string's text (None if longer than `MAX_FRAME_BYTES`, or not UTF-8) and the offset
    after it."""
    end = _skip_string(body, read, offset)
    start = offset + (-offset % 4) + 4
    if end - start - 1 > MAX_FRAME_BYTES:
        return None, end
    try:
        return bytes(body[start:end - 1]).decode("utf-8"), end
    except UnicodeDecodeError:
        return None, end


def _body(data: bytes) -> tuple[memoryview, dict[str, struct.Struct]]:
    if len(data) < 4 or data[0] != 0 or data[1] not in _READ:
        raise CdrError("not classic CDR (encapsulation "
                       f"{bytes(data[:2]).hex() or 'missing'})")
    return memoryview(data)[4:], _READ[data[1]]


def _read_stamp(body: memoryview, read: dict[str, struct.Struct], offset: int
                ) -> tuple[tuple[int, int], int]:
    sec, nanosec = _unpack(read["stamp"], body, offset)
    if not 0 <= nanosec < 1_000_000_000:
        raise CdrError(f"a stamp's nanoseconds out of range: {nanosec}")
    return (sec, nanosec), offset + 8


def _skip_string(body: memoryview, read: dict[str, struct.Struct], offset: int) -> int:
    offset += -offset % 4
    (length,) = _unpack(read["length"], body, offset)
    end = offset + 4 + length
    if length == 0 or end > len(body):
        raise CdrError(f"a string of length {length} at byte {offset} of {len(body)}")
    return end


def _unpack(layout: struct.Struct, body: memoryview, offset: int) -> tuple:
    if offset + layout.size > len(body):
        raise CdrError(f"{len(body)} bytes end before byte {offset + layout.size}")
    return layout.unpack_from(body, offset)
