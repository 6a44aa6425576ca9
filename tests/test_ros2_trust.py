"""What the ROS 2 world believes of an odometry and of who commands a robot
(`ros2/trust.py`), against hand-made cases: the numbers are the issue's (a foreign pose
3.3 m away in one 25 ms step, stamps in 2038 and 1901, a spin of 1.5 rad/s where 0.2 was sent)."""

from __future__ import annotations

import math

import pytest

from ros2.frames import stamp_of_step
from ros2.trust import (DRIVER_SETTLE_S, NANOSECONDS, UNKNOWN_NODE, UNNAMED_GRACE_S,
                              Endpoint, FleetTrust, OdometryGate, VelocityGate)

DT = 0.025
NOW = 1_798_000_000 * NANOSECONDS       # 2026-12


def _gate(**changes) -> OdometryGate:
    return OdometryGate(**{"frame": "odom", "dt": DT, "stamp_window": 1.0,
                           "jump_tolerance": 0.05, **changes})


def _ns(step: int) -> int:
    sec, nanosec = stamp_of_step(step, DT)
    return sec * NANOSECONDS + nanosec


def test_an_odometry_in_another_frame_or_none_is_rejected() -> None:
    gate = _gate()
    assert gate.check("odom", NOW, (0, 0, 0), NOW, None) is None
    assert gate.check("map", NOW, (0, 0, 0), NOW, None) == "frame"
    assert gate.check(None, NOW, (0, 0, 0), NOW, None) == "frame"   # a megabyte frame name


@pytest.mark.parametrize("year_seconds", [2_145_916_800, -2_208_988_800])   # 2038, 1901
def test_realtime_a_stamp_far_from_the_worlds_clock_is_rejected(year_seconds) -> None:
    gate = _gate()
    assert gate.check("odom", year_seconds * NANOSECONDS, (0, 0, 0), NOW, None) == "stamp"
    assert gate.check("odom", NOW + NANOSECONDS // 2, (0, 0, 0), NOW, None) is None


def test_realtime_a_stamp_older_than_the_newest_taken_is_rejected_a_repeat_ignored() -> None:
    gate = _gate()
    gate.take(NOW, (0, 0, 0))
    assert gate.check("odom", NOW - 1, (0, 0, 0), NOW, None) == "stamp_old"
    assert gate.check("odom", NOW, (0, 0, 0), NOW, None) == "repeat"


def test_lockstep_any_stamp_but_the_steps_is_rejected() -> None:
    gate = _gate()
    assert gate.check("odom", _ns(7), (0, 0, 0), None, 7) is None
    assert gate.check("odom", _ns(8), (0, 0, 0), None, 7) == "stamp"
    assert gate.check("odom", _ns(7) + 1, (0, 0, 0), None, 7) == "stamp"
    years_68 = _ns(7) + 68 * 365 * 86400 * NANOSECONDS
    assert gate.check("odom", years_68, (0, 0, 0), None, 7) == "stamp"
    gate.take(_ns(7), (0, 0, 0))
    assert gate.check("odom", _ns(7), (0, 0, 0), None, 8) == "repeat"


def test_a_pose_that_moved_farther_than_the_robot_can_is_a_jump() -> None:
    """Without limits the bound is the fastest command sent; with them, the limits."""
    gate = _gate()
    gate.take(_ns(100), (1.0, 1.0, 0.0))
    gate.commanded(0.3, 0.5)
    moved_3_3 = (1.0 + 3.3 / math.sqrt(2), 1.0 + 3.3 / math.sqrt(2), 0.0)   # the jump
    assert gate.check("odom", _ns(101), moved_3_3, None, 101) == "jump"
    step = (1.0 + 0.3 * DT, 1.0, 0.5 * DT)     # what the fastest command moves it
    assert gate.check("odom", _ns(101), step, None, 101) is None
    assert gate.check("odom", _ns(101), (1.0, 1.0, 0.5), None, 101) == "jump"   # a turn
    limited = _gate(v_max=0.22, omega_max=2.84)
    limited.take(NOW, (0.0, 0.0, 0.0))
    assert limited.check("odom", NOW + NANOSECONDS, (0.3, 0.0, 0.0), NOW, None) is None
    assert limited.check("odom", NOW + NANOSECONDS, (0.5, 0.0, 0.0), NOW, None) == "jump"


def _velocity(**changes) -> VelocityGate:
    return VelocityGate(**{"tolerance": (0.05, 0.25), "lost_after": 0.5, "dt": DT, **changes})


def test_a_reported_velocity_within_the_commands_sent_lately_fits() -> None:
    gate = _velocity()
    gate.sent_command(10.0, 400, 0.10, 0.0)
    gate.sent_command(10.025, 401, 0.20, 0.4)       # a base ramps between the two
    assert gate.check(0.15, 0.2, 10.05, None) is None
    assert gate.check(0.20, 0.4, 10.05, None) is None
    assert gate.mismatches == 0


def test_a_robot_that_does_something_else_for_long_enough_is_lost() -> None:
    """The issue's second commander: omega 1.5 where 0.2 was sent; lost after 0.5 s, not at
    the first report (a late report is not another commander)."""
    gate = _velocity()
    t = 10.0
    for k in range(40):
        gate.sent_command(t + k * DT, 400 + k, 0.1, 0.2)
        why = gate.check(0.1, 1.5, t + k * DT + 0.01, None)
        if k * DT < 0.5:
            assert why is None, k
    assert why is not None and "1.5 rad/s" in why and "another commander" in why
    assert gate.mismatches == 40


def test_lockstep_the_odometry_of_step_k_reports_the_command_of_step_k_minus_1() -> None:
    gate = _velocity()
    gate.sent_command(0.0, 4, 0.3, 0.0)
    assert gate.check(0.3, 0.0, 99.0, 5) is None
    assert gate.check(18.0, 0.0, 99.0, 5) is None         # once: counted, not yet lost
    assert gate.mismatches == 1
    for k in range(6, 6 + int(0.5 / DT) + 1):
        gate.sent_command(0.0, k - 1, 0.3, 0.0)
        why = gate.check(18.0, 0.0, 99.0, k)
    assert why is not None


def _trust(**changes) -> FleetTrust:
    return FleetTrust(("r1",), [("/r1/odom", "/r1/cmd_vel")], [_gate()], [_velocity()],
                      {"/fleet_world_run", "/fleet_stopper_run"})


DRIVER = Endpoint("/fleet_ros2_sim_paper", b"d" * 16)
WORLD = Endpoint("/fleet_world_run", b"w" * 16)
INTRUDER = Endpoint("/intruder", b"i" * 16)


def _settled(trust: FleetTrust) -> FleetTrust:
    """The graph has listed DRIVER alone long enough to be r1's driver."""
    for at in (0.0, DRIVER_SETTLE_S / 2):
        trust.graph({"/r1/odom": [DRIVER], "/r1/cmd_vel": [WORLD]}, at)
        assert trust.driver[0] is None
    trust.graph({"/r1/odom": [DRIVER], "/r1/cmd_vel": [WORLD]}, DRIVER_SETTLE_S)
    return trust


def test_the_driver_is_the_one_publisher_and_a_second_loses_the_robot() -> None:
    trust = _settled(_trust())
    assert trust.sender_problem(0, DRIVER.gid) is None and not trust.untrusted
    trust.graph({"/r1/odom": [DRIVER, INTRUDER], "/r1/cmd_vel": [WORLD]}, 1.0)
    assert "/r1/odom" in trust.untrusted[0] and "/intruder" in trust.untrusted[0]


def test_odometry_from_another_publisher_is_rejected_and_its_sender_named_by_the_graph(
        ) -> None:
    trust = _trust()
    assert trust.sender_problem(0, DRIVER.gid) == "unconfirmed"   # before the graph names it
    _settled(trust)
    assert trust.sender_problem(0, DRIVER.gid) is None
    assert trust.sender_problem(0, INTRUDER.gid) == "foreign"
    assert trust.foreign_messages == {"/r1/odom": 1} and not trust.untrusted
    trust.graph({"/r1/odom": [DRIVER, INTRUDER], "/r1/cmd_vel": [WORLD]}, 1.3)
    assert "/intruder" in trust.untrusted[0]
    unlisted = _settled(_trust())       # a sender the graph never lists: lost after a grace
    assert unlisted.sender_problem(0, INTRUDER.gid) == "foreign"
    unlisted.graph({"/r1/odom": [DRIVER], "/r1/cmd_vel": [WORLD]}, DRIVER_SETTLE_S + 0.1)
    assert not unlisted.untrusted
    unlisted.graph({"/r1/odom": [DRIVER], "/r1/cmd_vel": [WORLD]},
                   DRIVER_SETTLE_S + UNNAMED_GRACE_S + 0.2)
    assert INTRUDER.gid.hex() in unlisted.untrusted[0]


def test_two_publishers_at_the_start_leave_nobody_to_trust() -> None:
    """Also when discovery listed the intruder alone first, for less than the settling."""
    trust = _trust()
    trust.graph({"/r1/odom": [INTRUDER], "/r1/cmd_vel": []}, 0.0)
    trust.graph({"/r1/odom": [INTRUDER, DRIVER], "/r1/cmd_vel": []}, DRIVER_SETTLE_S / 2)
    assert "/intruder" in trust.untrusted[0] and DRIVER.node in trust.untrusted[0]


def test_a_commander_not_of_the_fleet_loses_the_robot_an_unnamed_one_after_a_grace() -> None:
    trust = _trust()
    unnamed = Endpoint(UNKNOWN_NODE, b"u" * 16)
    listed = {"/r1/odom": [DRIVER], "/r1/cmd_vel": [WORLD, unnamed]}
    trust.graph(listed, 0.0)
    trust.graph(listed, UNNAMED_GRACE_S / 2)
    assert not trust.untrusted            # the fleet's stopper, say, not named yet
    trust.graph(listed, UNNAMED_GRACE_S + 0.1)
    assert "/r1/cmd_vel" in trust.untrusted[0] and (b"u" * 16).hex() in trust.untrusted[0]
    named = _trust()
    named.graph({"/r1/odom": [DRIVER], "/r1/cmd_vel": [WORLD, INTRUDER]}, 0.0)
    assert "/r1/cmd_vel" in named.untrusted[0] and "/intruder" in named.untrusted[0]
    fleet = _trust()
    fleet.graph({"/r1/odom": [DRIVER], "/r1/cmd_vel": [
        WORLD, Endpoint("/fleet_stopper_run", b"s" * 16)]}, 0.0)
    assert not fleet.untrusted


def test_odometry_slower_than_the_steps_is_named() -> None:
    trust = _trust()
    for k in range(5):
        trust.took(0, float(k))                                     # 1 Hz
    assert trust.rates_hz() == [pytest.approx(1.0)]
    assert trust.slow(DT) == [{"robot": "r1", "topic": "/r1/odom", "hz": 1.0, "needed_hz": 40.0}]
    fast = _trust()
    for k in range(50):
        fast.took(0, k * DT)
    assert fast.slow(DT) == []
