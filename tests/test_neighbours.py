"""The grid search of the world's sensing and contact counting against brute force: the same
results bit for bit, ties and points on cell edges included."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from conftest import CONFIGS, PAPER_CASES
from engine.metrics import (CLEARANCE_ROUNDING_M, compute_metrics, contact_events,
                            contact_free_clearance, count_collisions)
from engine.runner import simulate
from protocol.scenario.spec import CircleObstacle, PolygonObstacle
from protocol.scenario.loading import load_scenario
from model import compiled, neighbours, sensing
from model.sensing import ObstacleField, polygon_nearest

OBSTACLES = (CircleObstacle((0.0, 0.0), 0.5, 0.3), CircleObstacle((3.0, 1.0), 0.0, 0.4),
             PolygonObstacle(((2.0, 2.0), (4.0, 2.0), (4.0, 3.0), (2.0, 3.0)), 0.3))


def _field(obstacles) -> ObstacleField:
    class S:  # the slice of a Scenario that ObstacleField reads
        pass
    s = S()
    s.obstacles = tuple(obstacles)
    return ObstacleField.from_scenario(s)  # type: ignore[arg-type]


def _sense(kernel, pose: np.ndarray, sigma: float, field: ObstacleField) -> list[np.ndarray]:
    n = len(pose)
    out = [np.empty((n, 2)), np.empty((n, 2)), np.empty(n, bool), np.empty(n),
           np.empty(n, bool), np.empty(n)]
    kernel(pose, 0.1, sigma, field.arrays(), out[0], tuple(out[1:]))
    return out


def _fleets(rng: np.random.Generator):
    """Random fleets: spread out, on a lattice of the security distance (points on cell edges,
    equal distances, duplicates), clustered, one far away, and single robots."""
    for trial in range(240):
        n = int(rng.integers(1, 80))
        heading = rng.uniform(-3, 3, n)
        kind = trial % 4
        if kind == 0:
            xy = rng.uniform(-10, 10, (n, 2))
        elif kind == 1:
            xy = rng.integers(-5, 5, (n, 2)) * 0.4
            heading = np.zeros(n)
        elif kind == 2:
            xy = rng.normal(0, 0.3, (n, 2))
        else:
            xy = rng.uniform(-1, 1, (n, 2))
            xy[0] = [500.0, -300.0]
        yield np.c_[xy, heading]


@pytest.mark.parametrize("obstacles", [(), OBSTACLES])
def test_grid_sensing_equals_brute_force_bit_for_bit(obstacles) -> None:
    rng = np.random.default_rng(11)
    field = _field(obstacles)
    for pose in _fleets(rng):
        for sigma in (0.4, 0.0, 2.5):
            grid = _sense(compiled.sense_all, pose, sigma, field)
            brute = _sense(compiled.sense_all_brute_force, pose, sigma, field)
            for a, b in zip(grid, brute):
                assert a.tobytes() == b.tobytes()


def test_grid_sensing_of_a_diverged_fleet_is_the_brute_force_one() -> None:
    pose = np.array([[0.0, 0.0, 0.0], [math.nan, 1.0, 0.0], [1.0, math.inf, 0.0],
                     [0.5, 0.0, 0.0]])
    grid = _sense(compiled.sense_all, pose, 0.4, _field(OBSTACLES))
    brute = _sense(compiled.sense_all_brute_force, pose, 0.4, _field(OBSTACLES))
    for a, b in zip(grid, brute):
        assert a.tobytes() == b.tobytes()


def test_the_nearest_robot_as_python_is_the_compiled_one() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        n = int(rng.integers(2, 30))
        x, y = rng.integers(-4, 4, n) * 0.4, rng.uniform(-2, 2, n)
        shape = neighbours.grid_shape(x, y, n, 0.4)
        grid = neighbours.build_grid(x, y, n, *shape)
        for i in range(n):
            args = (i, x, y, n, 0.4, 1.0, *shape, *grid)
            assert neighbours.nearest_robot(*args) == compiled.nearest_robot(*args)


@pytest.mark.parametrize("name", PAPER_CASES)
def test_paper_case_trajectories_are_the_brute_force_ones(name: str) -> None:
    s = load_scenario(CONFIGS / f"{name}.yaml")
    grid, brute = simulate(s).arrays(), simulate(s, brute_force_sensing=True).arrays()
    for key, array in brute.items():
        assert grid[key].tobytes() == array.tobytes(), key


# The collision count before it went step by step: every pair at every step at once.

def _contact_matrix(field: ObstacleField, body: np.ndarray, robot_radius: float) -> np.ndarray:
    """body [...,N,2] -> bool [...,N,N+C+P]: robot i touches robot j (j < N, symmetric, never
    itself), circle c (N + c) or polygon p (N + C + p)."""
    n = body.shape[-2]
    vec = body[..., :, None, :] - body[..., None, :, :]
    robot_robot = np.sqrt((vec * vec).sum(-1)) < 2.0 * robot_radius
    robot_robot &= ~np.eye(n, dtype=bool)
    parts = [robot_robot]
    if field.circle_center.shape[0]:
        vec = body[..., :, None, :] - field.circle_center
        parts.append(np.sqrt((vec * vec).sum(-1)) < robot_radius + field.circle_radius)
    for vertices in field.polygons:
        _, dist, inside = polygon_nearest(body, vertices)
        parts.append((inside | (dist < robot_radius))[..., None])
    return np.concatenate(parts, axis=-1)


def _count_contact_onsets(contacts: np.ndarray) -> int:
    n = contacts.shape[1]
    onset = contacts.copy()
    onset[1:] &= ~contacts[:-1]
    robot_pairs = np.triu(np.ones((n, n), dtype=bool), 1)
    return int((onset[:, :, :n] & robot_pairs).sum()) + int(onset[:, :, n:].sum())


class _Slice:
    def __init__(self, obstacles, robot_radius: float) -> None:
        self.obstacles = tuple(obstacles)
        self.robot_radius = robot_radius


def test_collisions_step_by_step_are_the_old_count() -> None:
    rng = np.random.default_rng(2)
    field = _field(OBSTACLES)
    for trial in range(40):
        n, steps = int(rng.integers(1, 25)), int(rng.integers(1, 30))
        start = rng.uniform(-3, 5, (n, 2))
        if trial % 2:
            start = rng.integers(-6, 6, (n, 2)) * 0.21      # exactly 2 r apart: not touching
        walk = np.cumsum(rng.normal(0, 0.15, (steps, n, 2)), axis=0) + start
        pose = np.concatenate([walk, np.zeros((steps, n, 1))], axis=-1)
        s: Any = _Slice(OBSTACLES, 0.105)
        matrix = _contact_matrix(field, walk, 0.105)
        expected = _count_contact_onsets(matrix)
        assert count_collisions(s, pose) == expected
        onsets = matrix.copy()
        onsets[1:] &= ~matrix[:-1]
        events = [(k, i, j) for k, i, j in zip(*np.nonzero(onsets)) if j >= n or j > i]
        assert [tuple(e) for e in contact_events(s, pose)] == events
        if steps > 2:   # in two pieces overlapping by a row: the same
            cut = steps // 2
            assert (count_collisions(s, pose[:cut + 1])
                    + count_collisions(s, pose[cut:], continues=True)) == expected


class _Sensed(_Slice):
    """The slice of a Scenario that `contact_free_clearance` reads too."""

    def __init__(self, obstacles, robot_radius: float, robot_sigma: float) -> None:
        super().__init__(obstacles, robot_radius)
        self.control_point_distance = 0.1        # `_sense`'s
        self.robot_security_distance = robot_sigma


def _true_clearance(pose: np.ndarray, s: _Sensed, field: ObstacleField) -> np.ndarray:
    """[T,N] the ideal sensing's clearance at each step's poses (every pair looked at)."""
    return np.stack([_sense(compiled.sense_all_brute_force, step, s.robot_security_distance,
                            field)[5] for step in pose])


def test_collisions_with_the_sensed_clearance_are_the_same_events() -> None:
    """The count told the clearances the ideal sensing found leaves out the robots whose
    clearance rules contact out (`contact_free_clearance`): the same events as looking at every
    robot, also where the bound is tight (bodies just touching with their control points
    pointing apart, so their clearance is just under the bound) and in pieces; and a bound a
    centimetre too low loses events, which this test sees."""
    rng = np.random.default_rng(5)
    # obstacles' sigmas large enough that the robots' term is the bound (tight for a pair)
    obstacles = (CircleObstacle((0.0, 0.0), 0.4, 0.5), CircleObstacle((3.0, 1.0), 0.45, 0.0),
                 PolygonObstacle(((2.0, 2.0), (4.0, 2.0), (4.0, 3.0), (2.0, 3.0)), 0.5))
    field = _field(obstacles)
    looked_past = 0
    for trial in range(40):
        n, steps = int(rng.integers(2, 25)), int(rng.integers(2, 30))
        sigma = (0.2, 0.41, 0.6)[trial % 3]       # 0.41 = 2 r + 2 d: the bound at its lowest
        start = rng.uniform(-3, 5, (n, 2))
        walk = np.cumsum(rng.normal(0, 0.15, (steps, n, 2)), axis=0) + start
        heading = rng.uniform(-3, 3, (steps, n, 1))
        if trial % 2:         # robot 1 just touches robot 0, both facing away from the other
            gap = 2 * 0.105 * (1 - 1e-9)
            walk[:, 0] += 20.0                    # away from the rest
            walk[:, 1] = walk[:, 0] + [gap, 0.0]
            heading[:, 0], heading[:, 1] = math.pi, 0.0
        pose = np.concatenate([walk, heading], axis=-1)
        s: Any = _Sensed(obstacles, 0.105, sigma)
        clearance = _true_clearance(pose, s, field)
        matrix = _contact_matrix(field, walk, 0.105)
        assert (clearance[matrix.any(-1)] < contact_free_clearance(s)).all()
        onsets = matrix.copy()
        onsets[1:] &= ~matrix[:-1]
        events = [(k, i, j) for k, i, j in zip(*np.nonzero(onsets)) if j >= n or j > i]
        assert [tuple(e) for e in contact_events(s, pose, clearance=clearance)] == events
        cut = steps // 2
        assert (count_collisions(s, pose[:cut + 1], clearance=clearance[:cut + 1])
                + count_collisions(s, pose[cut:], True, clearance=clearance[cut:])) == \
            len(events)
        looked_past += int((clearance > contact_free_clearance(s)).sum())
        if trial % 2:
            assert (clearance[:, :2] > contact_free_clearance(s) - 2 * CLEARANCE_ROUNDING_M).all()
    assert looked_past > 1000               # the hint did leave robots out
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("engine.metrics.CLEARANCE_ROUNDING_M", -0.01)
        assert len(contact_events(s, pose, clearance=clearance)) < len(events)


def test_an_engine_run_says_when_its_clearance_is_the_truth_and_counts_the_same() -> None:
    """A run with ideal sensing and no faults records the true clearance (`true_clearance`),
    and its collisions counted with it, whole or thinned, are those counted without; a run
    with a range finder or with faults does not say so."""
    s = load_scenario(CONFIGS / "paper-5-polygons.yaml", ["sensing.mode=ideal"])
    full = simulate(s)
    assert full.true_clearance
    arrays = full.arrays()
    plain = compute_metrics(s, arrays, 1.0)
    assert plain["collisions"] >= 3
    assert compute_metrics(s, arrays, 1.0, true_clearance=True) == plain
    assert compute_metrics(s, arrays, 1.0, threads=3, true_clearance=True) == plain
    thin = simulate(s, record_every=7)
    assert thin.running.true_clearance and thin.running.collisions == plain["collisions"]
    assert not simulate(load_scenario(CONFIGS / "paper-5-polygons.yaml",
                                      ["duration=1"])).true_clearance        # range finder
    lossy = ["sensing.mode=ideal", "duration=1", "faults=[{model: loss, probability: 0.2}]"]
    assert not simulate(load_scenario(CONFIGS / "paper-5-polygons.yaml", lossy)).true_clearance


def test_paper_case_collisions_are_the_old_count() -> None:
    s = load_scenario(CONFIGS / "paper-5-polygons.yaml")
    pose = simulate(s).pose
    field = sensing.ObstacleField.from_scenario(s)
    expected = _count_contact_onsets(_contact_matrix(field, pose[..., :2], s.robot_radius))
    assert expected > 0
    assert count_collisions(s, pose) == expected


def test_touching_pairs_along_a_ring_are_every_pair_within_reach() -> None:
    """Points along a large ring (dense along the outline, a bounding box mostly empty), some
    pairs closer than the reach: the contact grid's cells are as small as the reach allows,
    and the pairs found are exactly those of a look at every pair."""
    rng = np.random.default_rng(8)
    n, reach = 3000, 0.21
    angle = np.sort(rng.uniform(0, 2 * math.pi, n))
    x, y = 500.0 * np.cos(angle), 500.0 * np.sin(angle)       # ~1 m apart, some much closer
    shape = neighbours.contact_grid_shape(x, y, n, reach * (1 + neighbours.RING_SLACK))
    assert shape[2] < 2 * reach
    grid = compiled.build_grid(x, y, n, *shape)
    found = compiled.touching_pairs(x, y, n, reach, shape[3], shape[4], *grid)
    i, j = np.triu_indices(n, 1)
    close = np.hypot(x[i] - x[j], y[i] - y[j]) < reach
    assert len(found) == close.sum() > 10
    assert set(found.tolist()) == set((i[close] * n + j[close]).tolist())
