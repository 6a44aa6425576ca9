"""The world's own CDR bytes (`ros2/cdr.py`) against rclpy's serializer: ours read by
`deserialize_message` are the message field for field and as long as what `serialize_message`
writes (whose padding bytes are not defined: Fast DDS leaves whatever was in its buffer), and
what it writes is read back exactly; frames of every length modulo 8, so that every padding
case of the strings and doubles comes up."""

from __future__ import annotations

import math

import pytest

from ros2 import cdr
from ros2.node import ros2_missing

pytestmark = pytest.mark.skipif(ros2_missing() is not None, reason=f"{ros2_missing()}")

FRAMES = ["", "a", "ab", "odm", "odom", "map_1", "tb3_0/o", "base_lin", "base_footprint"]
STAMPS = [(0, 0), (12, 25_000_000), (2**31 - 1, 999_999_999), (-3, 1)]


def _serialize(msg) -> bytes:
    from rclpy.serialization import serialize_message
    return serialize_message(msg)


def _deserialize(data: bytes, kind):
    from rclpy.serialization import deserialize_message
    return deserialize_message(data, kind)


def _odometry(frame: str, child: str, stamp, pose, v: float, omega: float):
    from nav_msgs.msg import Odometry
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    msg.header.frame_id, msg.child_frame_id = frame, child
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y = pose[0], pose[1]
    q.x, q.y, q.z, q.w = pose[2:]
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = v, omega
    return msg


def test_an_odometry_with_a_megabyte_frame_name_is_read_without_its_frame() -> None:
    """A frame id no scenario can name (the world rejects its odometry) is not decoded."""
    msg = _odometry("x" * 1_000_000, "base_footprint", (5, 6), (1.0, 2.0, 0, 0, 0, 1), 0, 0)
    read = cdr.odometry_of(_serialize(msg))
    assert read.frame is None and (read.x, read.y, read.stamp) == (1.0, 2.0, (5, 6))
    edge = _odometry("y" * cdr.MAX_FRAME_BYTES, "c", (5, 6), (1.0, 2.0, 0, 0, 0, 1), 0, 0)
    assert cdr.odometry_of(_serialize(edge)).frame == "y" * cdr.MAX_FRAME_BYTES


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("stamp", STAMPS)
def test_an_odometry_is_rclpys_bytes_both_ways(frame, stamp) -> None:
    from nav_msgs.msg import Odometry
    pose = (1.25, -3.5, 0.0, 0.0, math.sin(0.35), math.cos(0.35))
    for child in ("base_footprint", frame, "c"):
        ours = cdr.odometry(*pose, 0.2, -0.7, stamp, frame, child)
        msg = _odometry(frame, child, stamp, pose, 0.2, -0.7)
        theirs = _serialize(msg)
        assert len(ours) == len(theirs) and _deserialize(ours, Odometry) == msg, (frame, child)
        assert cdr.pose_of(theirs) == (*pose, stamp)
        read = cdr.odometry_of(theirs)
        assert (read.frame, read.v, read.omega) == (frame, 0.2, -0.7), (frame, child)


def test_an_odometry_with_covariances_and_a_height_is_read_for_its_pose() -> None:
    """A real driver fills covariances and may put z anywhere: the pose is what is read."""
    msg = _odometry("odom", "base_link", (5, 6), (1.0, 2.0, 0.1, 0.2, 0.3, 0.9), 0.0, 0.0)
    msg.pose.pose.position.z = 0.7
    msg.pose.covariance = [float(i) for i in range(36)]
    msg.twist.covariance = [float(-i) for i in range(36)]
    assert cdr.pose_of(_serialize(msg)) == (1.0, 2.0, 0.1, 0.2, 0.3, 0.9, (5, 6))


@pytest.mark.parametrize("frame", FRAMES)
def test_a_stamped_command_is_rclpys_bytes_both_ways(frame) -> None:
    from geometry_msgs.msg import TwistStamped
    for stamp in STAMPS:
        msg = TwistStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
        msg.header.frame_id = frame
        msg.twist.linear.x, msg.twist.angular.z = 0.15, 1.5
        theirs = _serialize(msg)
        ours = cdr.twist_stamped(0.15, 1.5, stamp, frame)
        assert len(ours) == len(theirs) and _deserialize(ours, TwistStamped) == msg, frame
        assert cdr.command_of(theirs, stamped=True) == (0.15, 1.5, stamp)


def test_a_plain_command_is_rclpys_bytes_both_ways() -> None:
    from geometry_msgs.msg import Twist
    msg = Twist()
    msg.linear.x, msg.angular.z = -0.05, 0.25
    assert cdr.twist(-0.05, 0.25) == _serialize(msg)      # no padding in it
    assert cdr.command_of(_serialize(msg), stamped=False) == (-0.05, 0.25, None)


def test_a_big_endian_publisher_is_read_too() -> None:
    import struct
    stamped = (b"\x00\x00\x00\x00" + struct.pack(">iI", 7, 8) + struct.pack(">I", 5)
               + b"odom\x00" + b"\x00" * 7 + struct.pack(">6d", 0.5, 0, 0, 0, 0, -0.25))
    assert cdr.command_of(stamped, stamped=True) == (0.5, -0.25, (7, 8))


def test_bytes_that_are_not_the_message_are_refused() -> None:
    good = cdr.odometry(1, 2, 0, 0, 0, 1, 0, 0, (1, 2), "odom", "base_footprint")
    with pytest.raises(cdr.CdrError, match="too short"):
        cdr.pose_of(good[:-8])
    with pytest.raises(cdr.CdrError, match="not classic CDR"):
        cdr.pose_of(b"\x00\x07" + good[2:])            # XCDR2
    with pytest.raises(cdr.CdrError, match="string of length"):
        cdr.pose_of(good[:12] + b"\xff\xff\xff\x7f" + good[16:])
    with pytest.raises(cdr.CdrError, match="nanoseconds"):
        cdr.command_of(cdr.twist_stamped(0, 0, (1, 2_000_000_000), "x"), True)
    with pytest.raises(cdr.CdrError):
        cdr.command_of(b"", stamped=False)
    with pytest.raises(cdr.CdrError, match="end before"):
        cdr.command_of(cdr.twist(1, 2)[:-1], stamped=False)
