"""The pure parts of the ROS 2 world: frames, stamps, odometry checks and the `ros2` section
(no rclpy needed)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIGS, ROOT
from protocol.scenario.errors import ScenarioError
from protocol.scenario.loading import load_scenario
from protocol.scenario.parse import parse_scenario
from protocol.scenario.sections.ros2 import ros2_of
from protocol.scenario.serialise import scenario_to_dict
from ros2.frames import (odometry_problem, quaternion_of_yaw, stamp_of_step, step_of_stamp,
                               to_fleet_frame, to_odometry_frame, unwrapped_yaw,
                               yaw_of_quaternion)


def test_a_heading_crosses_a_quaternion_and_back() -> None:
    assert quaternion_of_yaw(math.pi / 2) == pytest.approx((0, 0, math.sqrt(0.5), math.sqrt(0.5)))
    for theta in np.linspace(-math.pi + 1e-9, math.pi, 1001):
        assert yaw_of_quaternion(*quaternion_of_yaw(theta)) == pytest.approx(theta, abs=1e-15)


def test_the_yaw_of_a_tilted_rotation_is_its_heading() -> None:
    """A rotation with roll and pitch too (a robot on a slope): the heading of its x axis,
    from the rotation matrix the quaternion makes."""
    rng = np.random.default_rng(3)
    for _ in range(100):
        q = rng.normal(size=4)
        x, y, z, w = q / np.linalg.norm(q)
        r00 = 1 - 2 * (y * y + z * z)           # the rotated x axis: (r00, r10, r20)
        r10 = 2 * (x * y + w * z)
        assert yaw_of_quaternion(x, y, z, w) == pytest.approx(math.atan2(r10, r00), abs=1e-12)


def test_a_wrapped_yaw_is_put_next_to_the_previous_one() -> None:
    assert unwrapped_yaw(-math.pi + 0.1, math.pi - 0.1) == pytest.approx(math.pi + 0.1)
    assert unwrapped_yaw(0.2, 4 * math.pi) == pytest.approx(4 * math.pi + 0.2)
    assert unwrapped_yaw(0.3, 0.25) == 0.3


@pytest.mark.parametrize("dt", [0.025, 0.05, 0.01, 1 / 30])
def test_a_step_survives_its_stamp(dt: float) -> None:
    for k in [0, 1, 2, 39, 40, 7999, 8000, 123_457, 9_999_999]:
        sec, nanosec = stamp_of_step(k, dt)
        assert 0 <= nanosec < 1_000_000_000
        assert step_of_stamp(sec, nanosec, dt) == k
    assert stamp_of_step(40, 0.025) == (1, 0)


def test_odometry_that_is_no_pose_is_named() -> None:
    ok = (1.0, 2.0, *quaternion_of_yaw(0.3))
    assert odometry_problem(*ok, bound=100.0) is None
    assert odometry_problem(math.nan, *ok[1:], bound=100.0) == "not finite"
    assert odometry_problem(1.0, math.inf, *ok[2:], bound=100.0) == "not finite"
    assert "out of the frame" in odometry_problem(1e5, *ok[1:], bound=100.0)
    assert "not a rotation" in odometry_problem(1.0, 2.0, 0, 0, 0, 0, bound=100.0)


def test_an_odometry_frame_is_placed_in_the_fleets_and_back() -> None:
    origin = (1.0, -2.0, math.pi / 2)
    assert to_fleet_frame(origin, 1.0, 0.0, 0.0) == pytest.approx((1.0, -1.0, math.pi / 2))
    rng = np.random.default_rng(1)
    for x, y, theta in rng.normal(size=(50, 3)):
        back = to_odometry_frame(origin, *to_fleet_frame(origin, x, y, theta))
        assert back == pytest.approx((x, y, theta), abs=1e-12)


def test_the_ros2_section_resolves_every_robots_topics() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    assert s.ros2 is None
    default = ros2_of(s)
    assert [(rid, r.odom_topic, r.cmd_vel_topic, r.cmd_vel_type) for rid, r in default.robots] \
        == [(rid, f"/{rid}/odom", f"/{rid}/cmd_vel", "TwistStamped") for rid in s.robot_ids]
    assert default.max_age(s.dt) == 2 * s.dt
    data = scenario_to_dict(s)
    assert default.tick == "odometry" and default.sensing == "scenario"
    ranged = scenario_to_dict(load_scenario(CONFIGS / "paper-5-polygons.yaml"))
    assert ros2_of(parse_scenario(ranged)).sensing == "scan"      # a range finder: its scans
    ranged["ros2"] = {"sensing": "scenario"}
    assert parse_scenario(ranged).ros2.sensing == "scenario"
    data["ros2"] = {"namespace": "/tb3_{id}", "domain_id": 7, "odom_origin": "start",
                    "tick": "clock", "robots": {"r2": {"cmd_vel_type": "Twist", "odom_topic": "/odom_b",
                                      "odom_origin": [1, 2, 0.5]}}}
    ros2 = parse_scenario(data).ros2
    robots = dict(ros2.robots)
    assert ros2.domain_id == 7 and ros2.tick == "clock"
    assert robots["r1"].cmd_vel_topic == "/tb3_r1/cmd_vel"
    assert robots["r1"].odom_origin == s.robots[0].pose
    assert (robots["r2"].odom_topic, robots["r2"].cmd_vel_type, robots["r2"].odom_origin) == \
        ("/odom_b", "Twist", (1.0, 2.0, 0.5))
    again = parse_scenario(data)
    assert parse_scenario(scenario_to_dict(again)) == again


@pytest.mark.parametrize("section, path, words", [
    ({"robots": {"r9": {}}}, "ros2.robots.r9", "not a robot"),
    ({"cmd_vel_type": "Twst"}, "ros2.cmd_vel_type", "TwistStamped, Twist"),
    ({"odom_topic": "9odom"}, "ros2.odom_topic", "topic name"),
    ({"domain_id": 233}, "ros2.domain_id", "<= 232"),
    ({"namespace": "/shared"}, "ros2", "r1's too"),
    ({"frmae": "map"}, "ros2.frmae", "did you mean 'frame'"),
    ({"odom_origin": [1, 2]}, "ros2.odom_origin", "[x, y, theta] or start"),
    ({"odometry_max_age": 0}, "ros2.odometry_max_age", "> 0"),
    ({"tick": "odom"}, "ros2.tick", "odometry, clock"),
    ({"robots": {"r1": {"namespace": "bad space"}}}, "ros2.robots.r1.namespace", "namespace"),
])
def test_a_bad_ros2_section_names_its_key(section, path, words) -> None:
    data = scenario_to_dict(load_scenario(CONFIGS / "paper-4-agents.yaml"))
    data["ros2"] = section
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(data)
    assert f"{path}:" in str(caught.value) and words in str(caught.value), str(caught.value)


@pytest.mark.parametrize("argv", [["run", "{config}", "--world", "ros2"], ["ros2-sim", "{config}"]])
def test_without_ros2_installed_a_ros2_command_says_which_extra_in_one_line(argv) -> None:
    """rclpy blocked (as if the [ros2] extra were not installed): one line, exit code 2."""
    argv = [a.format(config=CONFIGS / "paper-4-agents.yaml") for a in argv]
    code = ("import sys; sys.modules['rclpy'] = None; from orchestrator.cli import main; "
            f"sys.exit(main({argv!r}))")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install -e '.[ros2]'" in lines[0] and "rclpy" in lines[0], \
        done.stderr


def test_a_measured_scan_gives_the_nearest_point_to_the_control_point() -> None:
    """A scan from the body's centre of one disc, at 3600 beams: the reading at the control
    point (d ahead) is the ideal one (the nearest surface point of the disc) to within the
    beams' spacing; no hit in range is no reading."""
    from model import compiled
    from model.sensing import ObstacleField, body_scan, scan_nearest
    data = scenario_to_dict(load_scenario(CONFIGS / "paper-4-agents.yaml"))
    data["robots"] = [{"id": "r1", "pose": [0.0, 0.0, 0.3], "z": [0.0, 0.0]}]
    data["graph"] = {"edges": []}
    data["leader"] = "r1"
    data["obstacles"] = [{"kind": "circle", "center": [1.5, 0.8], "sigma": 0.3, "radius": 0.4}]
    s = parse_scenario(data)
    d = s.control_point_distance
    pose = np.array([s.robots[0].pose])
    ranges = body_scan(ObstacleField.from_scenario(s), pose, s.robot_radius, 3600, 4.0,
                       compiled.beam_hits)
    (ox, oy), sigma, valid, clearance = scan_nearest(ranges[0], 0.0, 2 * math.pi / 3600, 0.0,
                                                     4.0, d, 0.3)
    theta = 0.3
    alpha = np.array([d * math.cos(theta), d * math.sin(theta)])
    to_centre = np.array([1.5, 0.8]) - alpha
    rho = np.linalg.norm(to_centre) - 0.4                # the ideal distance to the surface
    ideal = to_centre / np.linalg.norm(to_centre) * rho  # world frame
    c, s_ = math.cos(theta), math.sin(theta)
    ideal_robot = (c * ideal[0] + s_ * ideal[1], -s_ * ideal[0] + c * ideal[1])
    assert valid and sigma == 0.3
    assert (ox, oy) == pytest.approx(ideal_robot, abs=2e-3)
    assert clearance == pytest.approx(rho - 0.3, abs=1e-3)
    far = scan_nearest(np.full(10, math.inf), 0.0, 0.1, 0.1, 4.0, d, 0.3)
    assert far == ((0.0, 0.0), 0.3, False, math.inf)
