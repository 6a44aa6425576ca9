"""World kinematics, sensing and contacts against closed forms and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from protocol.scenario.geometry import obstacle_distance
from protocol.scenario.spec import CircleObstacle, PolygonObstacle
import references
from model import kinematics, sensing

rng = np.random.default_rng(3)


def test_integration_is_exact_on_arcs() -> None:
    """Constant (v, omega) for time T: the closed-form circle, however many steps it takes."""
    v, w, total = 0.7, 0.9, 5.0
    for steps in (1, 7, 200):
        pose = (1.0, -2.0, 0.3)
        for _ in range(steps):
            pose = kinematics.integrate(*pose, v, w, total / steps)
        th = 0.3 + w * total
        expected = [1.0 + v / w * (math.sin(th) - math.sin(0.3)),
                    -2.0 - v / w * (math.cos(th) - math.cos(0.3)), th]
        assert_allclose(pose, expected, atol=1e-12)


def test_integration_straight_line_and_spin() -> None:
    assert_allclose(kinematics.integrate(0.0, 0.0, math.pi / 4, 2.0, 0.0, 0.5),
                    [math.sqrt(0.5), math.sqrt(0.5), math.pi / 4], atol=1e-15)
    assert kinematics.integrate(1.0, 1.0, 0.0, 0.0, 3.0, 0.5) == (1.0, 1.0, 1.5)
    # tiny turn rates take the arc formula without loss against the straight line
    assert_allclose(kinematics.integrate(0.0, 0.0, 0.0, 1.0, 1e-12, 1.0), [1.0, 5e-13, 1e-12],
                    rtol=1e-12, atol=1e-24)


def test_saturation() -> None:
    assert kinematics.saturate(-3.0, 5.0, 0.5, 1.0) == (-0.5, 1.0)
    assert kinematics.saturate(0.1, -0.2, 0.5, 1.0) == (0.1, -0.2)
    assert kinematics.saturate(9.0, -9.0, math.inf, math.inf) == (9.0, -9.0)


def _field(obstacles):
    class S:  # the slice of a Scenario that ObstacleField reads
        pass
    s = S()
    s.obstacles = tuple(obstacles)
    return sensing.ObstacleField.from_scenario(s)  # type: ignore[arg-type]


def _ideal(field, alpha, i=0):
    alpha = np.asarray(alpha, float)
    return sensing.nearest_obstacle(i, alpha[:, 0], alpha[:, 1], len(alpha), 0.4, *field.arrays())


SQUARE = PolygonObstacle(((2.0, 2.0), (4.0, 2.0), (4.0, 3.0), (2.0, 3.0)), 0.3)
HEXAGON = PolygonObstacle(tuple((-3 + math.cos(a), 1 + 0.7 * math.sin(a))
                                for a in np.linspace(0, 2 * math.pi, 7)[:-1]), 0.2)
COLUMN = CircleObstacle((0.0, -2.0), 0.6, 0.0)
DRUM = CircleObstacle((1.0, 4.0), 0.3, 0.5)


def _brute_nearest(o, p, samples=20000):
    if isinstance(o, CircleObstacle):
        a = np.linspace(0, 2 * np.pi, samples)
        pts = np.stack([o.center[0] + o.radius * np.cos(a), o.center[1] + o.radius * np.sin(a)], 1)
    else:
        v = np.array(o.vertices)
        t = np.linspace(0, 1, samples // len(v))[:, None]
        pts = np.concatenate([v[i] + t * (v[(i + 1) % len(v)] - v[i]) for i in range(len(v))])
    return pts[np.argmin(np.linalg.norm(pts - p, axis=1))]


@pytest.mark.parametrize("obstacle", [SQUARE, HEXAGON, COLUMN, DRUM], ids=str)
def test_ideal_nearest_point_matches_brute_force(obstacle) -> None:
    field = _field([obstacle])
    for p in rng.uniform(-5, 5, size=(30, 2)):
        ox, oy, inside, sigma, valid, clearance = _ideal(field, [p])
        assert valid and sigma == obstacle.sigma
        assert_allclose(p + [ox, oy], _brute_nearest(obstacle, p), atol=2e-3)
        expected = obstacle_distance(obstacle, tuple(p))
        assert clearance == pytest.approx(expected - obstacle.sigma, abs=1e-9)
        assert inside == (expected < 0)


def test_ideal_sensing_picks_smallest_clearance_and_sees_robots() -> None:
    field = _field([COLUMN])
    # robot 0 is 1.0 from the column (clearance 0.4) and 0.5 from robot 1 (clearance 0.1)
    alpha = [[0.0, -1.0], [0.5, -1.0]]
    assert _ideal(field, alpha, 0) == (0.5, 0.0, False, 0.4, True, pytest.approx(0.1))
    assert _ideal(field, alpha, 1)[:2] == (-0.5, 0.0)
    assert not _ideal(_field([]), alpha[:1])[4]
    assert sensing.to_robot_frame(1.0, 0.0, 0.0, 1.0) == (0.0, -1.0)   # heading +y


@pytest.mark.parametrize("beams", [90, 360, 720])
def test_range_finder_agrees_with_ideal_within_beam_resolution(beams: int) -> None:
    obstacles = [SQUARE, HEXAGON, DRUM]
    field = _field(obstacles)
    resolution = 2 * math.pi / beams
    checked = 0
    for _ in range(200):
        p = rng.uniform(-5, 5, size=(1, 2))
        distances = [obstacle_distance(o, tuple(p[0])) for o in obstacles]
        if min(distances) <= 0.05 or min(distances) > 2.5:
            continue
        theta = rng.uniform(-np.pi, np.pi, 1)
        ox, oy = _ideal(field, p)[:2]
        ideal = np.array(sensing.to_robot_frame(ox, oy, math.cos(theta[0]), math.sin(theta[0])))
        scan = sensing.range_scan(field, p, theta, p, 0.1, 0.4, beams, 3.0, 0.0,
                                  np.random.default_rng(0))
        rho = np.linalg.norm(ideal)
        # a beam is never nearer than the nearest point, and the nearest hit is within one beam
        # spacing of arc (rho * 2 pi / beams) of it
        assert scan.valid[0]
        hit = np.linalg.norm(scan.offset_robot[0])
        assert rho - 1e-9 <= hit <= rho * (1 + resolution)
        assert np.linalg.norm(scan.offset_robot[0] - ideal) <= 2 * rho * resolution
        checked += 1
    assert checked > 50


@pytest.mark.parametrize("robots, obstacles", [
    (5, [SQUARE, HEXAGON, DRUM]), (1, [SQUARE]), (3, []), (4, [DRUM, CircleObstacle((0, 0), 0.2)])])
def test_beam_hits_equal_the_vectorised_scan_bit_for_bit(robots, obstacles) -> None:
    """The scalar beams (plain and compiled) against the numpy form over robots x beams x
    objects: the same ranges and sigmas to the last bit, robots' bodies included."""
    from model import compiled
    field = _field(obstacles)
    for _ in range(20):
        alpha = rng.uniform(-5, 5, size=(robots, 2))
        theta = rng.uniform(-np.pi, np.pi, robots)
        body = alpha - 0.1 * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
        want = references.range_scan_vectorised(field, alpha, theta, body, 0.15, 90, 0.35)
        angle = theta[:, None] + 2.0 * np.pi * np.arange(90) / 90
        for hits in (sensing.beam_hits, compiled.beam_hits):
            got = np.empty((robots, 90)), np.empty((robots, 90))
            hits((alpha[:, 0].copy(), alpha[:, 1].copy(), np.cos(angle), np.sin(angle)),
                 field.arrays(), (body[:, 0].copy(), body[:, 1].copy(), 0.15, 0.35), got)
            assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        assert np.isfinite(want[0]).any() or not obstacles


def test_range_finder_noise_is_seeded_and_range_is_limited() -> None:
    field = _field([DRUM])
    p = np.array([[1.0, 2.0]])
    def scan(max_range: float, noise: float):
        return sensing.range_scan(field, p, np.zeros(1), p, 0.1, 0.4, 360, max_range, noise,
                                  np.random.default_rng(5))
    a, b = scan(3.0, 0.01), scan(3.0, 0.01)
    assert np.array_equal(a.offset_robot, b.offset_robot)
    far = scan(1.0, 0.0)
    assert not far.valid[0]


def test_range_finder_sees_other_robots_bodies() -> None:
    alpha = np.array([[0.0, 0.0], [1.0, 0.0]])
    body = np.array([[-0.1, 0.0], [0.9, 0.0]])
    scan = sensing.range_scan(_field([]), alpha, np.zeros(2), body, 0.1, 0.3, 360, 3.0, 0.0,
                              np.random.default_rng(0))
    assert_allclose(scan.offset_robot[0], [0.8, 0.0], atol=1e-12)   # 0.9 - 0.1 to the surface
    assert_allclose(scan.offset_robot[1], [-1.0, 0.0], atol=1e-12)


def test_contacts_count_onsets() -> None:
    body = np.zeros((4, 2, 2))
    body[:, 0] = [[0, 0], [0, -1.95], [0, -1.95], [0, 0]]          # on the column at k = 1, 2
    body[:, 1] = [[5, 5], [5, 5], [3, 1.95], [0.15, 0]]            # square at k=2, robot 0 at k=3
    from engine.metrics import count_collisions

    class S:  # the slice of a Scenario that count_collisions reads
        obstacles = (COLUMN, SQUARE)
        robot_radius = 0.105
    pose = np.concatenate([body, np.zeros((4, 2, 1))], axis=-1)
    assert count_collisions(S(), pose) == 3               # type: ignore[arg-type]
    assert count_collisions(S(), pose[1:2]) == 1          # type: ignore[arg-type]  column
    assert count_collisions(S(), pose[2:3]) == 2          # type: ignore[arg-type]  + square
    assert count_collisions(S(), pose[:2]) == 1           # type: ignore[arg-type]
    assert count_collisions(S(), pose[2:], continues=True) == 1   # type: ignore[arg-type]


def test_moving_every_robot_at_once_is_saturating_and_integrating_each() -> None:
    """The world's one compiled call per step gives, bit for bit, what saturating and
    integrating each robot with the Python functions gives (what the reference run does)."""
    from model import compiled
    n = 7
    pose = rng.normal(size=(n, 3))
    commands = rng.normal(size=(n, 2)) * 2.0
    commands[0] = (0.3, 0.0)                   # no turn: the straight-line branch
    expected_pose, expected_applied = pose.copy(), np.empty((n, 2))
    for i in range(n):
        v, w = kinematics.saturate(float(commands[i, 0]), float(commands[i, 1]), 1.0, 1.5)
        expected_applied[i] = (v, w)
        expected_pose[i] = kinematics.integrate(*(float(a) for a in pose[i]), v, w, 0.025)
    applied = np.empty((n, 2))
    compiled.move_all(pose, commands, 1.0, 1.5, 0.025, applied)
    assert np.array_equal(pose, expected_pose) and np.array_equal(applied, expected_applied)
    assert np.any(np.abs(commands) > 1.5)      # some commands were saturated


def test_compiled_world_functions_are_bit_identical_to_python() -> None:
    from model import compiled
    field = _field([SQUARE, HEXAGON, COLUMN, DRUM])
    for _ in range(200):
        alpha = rng.uniform(-5, 5, size=(4, 2))
        i = int(rng.integers(0, 4))
        args = (i, alpha[:, 0], alpha[:, 1], 4, 0.4, *field.arrays())
        py = sensing.nearest_obstacle(i, list(alpha[:, 0]), list(alpha[:, 1]), 4, 0.4,
                                      *[a.tolist() for a in field.arrays()])
        assert py == compiled.nearest_obstacle(*args)
        x, y, th, v, w = (float(a) for a in rng.normal(size=5))
        assert kinematics.integrate(x, y, th, v, w, 0.025) == \
            compiled.integrate(x, y, th, v, w, 0.025)
        assert kinematics.control_point(x, y, th, 0.1) == compiled.control_point(x, y, th, 0.1)
        assert sensing.to_robot_frame(x, y, math.cos(th), math.sin(th)) == \
            compiled.to_robot_frame(x, y, math.cos(th), math.sin(th))
