"""The paper's scenarios run in-process, against the paper's reported outcomes and the figures
the docs quote (README's table of the paper's cases, docs/decisions.md, docs/results.md): each
case is `bench/paper_cases.py`'s, which prints the same figures."""

from __future__ import annotations

import copy
import functools
import importlib.util

import numpy as np
import pytest

from conftest import CONFIGS, ROOT, raw_config
from protocol.scenario.loading import apply_override, load_scenario
from engine.metrics import compute_metrics
from engine.runner import simulate
from protocol.scenario.parse import parse_scenario


def _load_bench():
    spec = importlib.util.spec_from_file_location("paper_cases", ROOT / "bench" / "paper_cases.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


bench = _load_bench()


@functools.lru_cache(maxsize=None)
def case(label: str) -> dict:
    """bench/paper_cases.py's figures of one case (a config with the overrides the docs state)."""
    return bench.measure(*bench.CASES[label])


@functools.lru_cache(maxsize=None)
def run(name: str, *overrides: str):
    s = load_scenario(CONFIGS / f"{name}.yaml", list(overrides))
    traj = simulate(s)
    return s, traj, compute_metrics(s, traj.arrays(), traj.wall_s)


def test_ten_agents_end_in_formation_at_5_minus_1() -> None:
    """Sec. 4.2 (README table): the virtual centre ends at (5.007, -1.005), every robot avoids,
    no contact."""
    m = case("10-agents")["metrics"]
    assert np.hypot(m["final_virtual_centre"][0] - 5.0, m["final_virtual_centre"][1] + 1.0) < 0.05
    np.testing.assert_allclose(m["final_virtual_centre"], [5.007, -1.005], atol=5e-4)
    assert m["final_formation_spread"] < 0.02
    assert m["avoidance_activated"] == [f"r{i}" for i in range(1, 11)]
    assert m["collisions"] == 0


def test_ten_agents_largest_changes_come_at_a_nearest_obstacle_switch() -> None:
    """docs/results.md, nearest-obstacle switching (D7): the run's largest per-step changes,
    |dv| 0.17 m/s and |domega| 2.4 rad/s, are r3's at t = 136.3 s, where its nearest obstacle
    switches between the column at (0, -5.8) and the leader r1 with both inside their security
    distances; 123 robot-steps exceed the jump thresholds, 48 of them within two steps of such
    a switch."""
    result = case("10-agents")
    m, largest = result["metrics"], result["largest_change"]
    assert m["max_dv"] == pytest.approx(0.17, abs=0.005)
    assert m["max_dw"] == pytest.approx(2.4, abs=0.05)
    assert m["velocity_jumps"] == 123
    assert result["jumps_within_2_steps_of_a_switch"] == 48
    for change in largest.values():
        assert change["robot"] == "r3" and change["t"] == pytest.approx(136.3, abs=0.1)
        assert set(change["nearest"]) == {"column (0, -5.8)", "r1"}


def test_release_rule_frees_the_ten_agent_leader() -> None:
    """D3 (docs/decisions.md), with `configs/paper-10-agents.yaml --set controller.release=paper`:
    releasing only when rho > sigma holds the leader at the column at (-1, 5.3) for 20.6 s
    (t = 51.4 to 71.9 s: the task regulates rho to sigma, so it never lets go by itself) until
    the formation drags it off onto the other robots; the run never recovers: 6 robot-robot
    contacts near t = 108 s, max |dv| 4.09 m/s, |omega| dt up to 0.99 rad (warned), the leader
    ends at (4.14, -1.19), 1.36 m from its reference, spread 2.2 m. The inward rule (the default) lets the
    leader pass in 5 s and the formation ends at its target."""
    s, inward, inward_m = run("paper-10-agents")
    _, paper, _ = run("paper-10-agents", "controller.release=paper")
    leader = s.index_of("r1")
    passing = case("10-agents")["leader_longest_at_obstacle"]
    assert passing["obstacle"] == "column (-1, 5.3)" and passing["s"] < 5.1
    late = inward.t >= 60.0
    assert (paper.h[late, leader] == 1.0).mean() > 0.5     # held by the avoidance task
    assert (inward.h[late, leader] == 1.0).mean() < 0.05
    assert inward_m["leader_tracking_error_final"] < 0.01

    held = case("10-agents release paper")
    m = held["metrics"]
    at = held["leader_longest_at_obstacle"]
    assert at["obstacle"] == "column (-1, 5.3)"
    assert at["s"] == pytest.approx(20.6, abs=0.05)
    assert (at["from"], at["to"]) == (pytest.approx(51.4, abs=0.05), pytest.approx(71.9, abs=0.05))
    assert m["collisions"] == 6
    assert {frozenset((c["robot"], c["with"])) for c in held["contacts"]} <= {
        frozenset(p) for p in (("r2", "r8"), ("r2", "r6"), ("r3", "r8"), ("r2", "r3"))}
    assert all(108.0 < c["t"] < 109.0 for c in held["contacts"])
    assert m["max_dv"] == pytest.approx(4.09, abs=0.005)
    assert m["max_omega_dt"] == pytest.approx(0.99, abs=0.005) and m["warnings"]
    np.testing.assert_allclose(held["leader_final_pose"][:2], [4.14, -1.19], atol=0.005)
    assert m["leader_tracking_error_final"] == pytest.approx(1.36, abs=0.005)
    assert m["final_formation_spread"] == pytest.approx(2.2, abs=0.05)


def test_four_agent_transition_is_continuous_and_literal_jumps() -> None:
    """D2, README table: max per-step |dv| 0.003 m/s with the corrected transition, 0.098 m/s
    and 19 jumps with eq. (42) as printed (`--set controller.transition=literal`)."""
    cont = case("4-agents")["metrics"]
    lit = case("4-agents literal")["metrics"]
    assert cont["max_dv"] == pytest.approx(0.003, abs=0.0005)
    assert lit["max_dv"] == pytest.approx(0.098, abs=0.0005)
    assert cont["velocity_jumps"] == 0
    assert lit["velocity_jumps"] == 19
    assert cont["collisions"] == 0


def test_four_agent_r3_never_avoids() -> None:
    """docs/results.md: with the assumed cycle graph r3 never comes within sigma of anything
    (its smallest clearance is 0.15 m); r1, r2 and r4 avoid."""
    result = case("4-agents")
    assert result["metrics"]["avoidance_activated"] == ["r1", "r2", "r4"]
    assert "r3" not in result["first_avoid_s"]
    s, traj, _ = run("paper-4-agents")
    assert traj.clearance[:, s.index_of("r3")].min() == pytest.approx(0.15, abs=0.005)


def test_neighbour_velocities_delayed_leave_a_lag_exact_remove_it() -> None:
    """D5: final formation spread 7.6 mm (4 agents) and 4.5 mm (10 agents) with one-step-old
    neighbour velocities, below 0.1 mm with `--set controller.neighbour_velocity=exact`."""
    assert case("4-agents")["metrics"]["final_formation_spread"] == pytest.approx(0.0076, abs=5e-5)
    assert case("10-agents")["metrics"]["final_formation_spread"] == pytest.approx(0.0045,
                                                                                  abs=5e-5)
    assert case("4-agents exact")["metrics"]["final_formation_spread"] < 1e-4
    assert case("10-agents exact")["metrics"]["final_formation_spread"] < 1e-4


def test_polygons_as_printed_are_too_fast_to_avoid() -> None:
    """Sec. 4.3 as printed (docs/results.md): the reference moves at up to 2.9 m/s (t = 9 s,
    in the sinusoid; 2.6 m/s on the line), and all five robots touch the pentagon (polygon 1)
    between t = 3.4 and 3.9 s."""
    result = case("5-polygons")
    assert result["reference_top_speed"]["m_s"] == pytest.approx(2.9, abs=0.05)
    assert result["reference_top_speed"]["t"] == pytest.approx(9.0, abs=0.05)
    s, traj, _ = run("paper-5-polygons")
    on_line = traj.t[:-1] < 7.0
    line_speed = np.linalg.norm(np.diff(traj.reference, axis=0), axis=1)[on_line] / s.dt
    assert line_speed.max() == pytest.approx(2.6, abs=0.05)
    assert result["metrics"]["collisions"] == 5
    assert sorted(c["robot"] for c in result["contacts"]) == ["r1", "r2", "r3", "r4", "r5"]
    assert {c["with"] for c in result["contacts"]} == {"polygon 1"}
    assert all(3.4 <= c["t"] <= 3.95 for c in result["contacts"])


def test_polygons_slowed_ten_times_still_touch_the_pentagon() -> None:
    """Sec. 4.3 slowed down ten times (`--set reference.line_duration=70 --set
    reference.sine_duration=40 --set duration=130`, docs/results.md): the leader r3 is held at
    the pentagon for 44 s (t = 32.0 to 75.9 s), one contact (r2 with the pentagon at t = 76.05 s),
    max |dv| 2.60 m/s, 6651 velocity jumps, |omega| dt up to 0.70 rad (warned); the formation
    then ends in place."""
    result = case("5-polygons slowed x10")
    m = result["metrics"]
    assert result["contacts"] == [{"robot": "r2", "with": "polygon 1",
                                   "t": pytest.approx(76.05, abs=1e-6)}]
    at = result["leader_longest_at_obstacle"]
    assert at["obstacle"] == "polygon 1"
    assert at["s"] == pytest.approx(44.0, abs=0.1)
    assert m["max_dv"] == pytest.approx(2.60, abs=0.005)
    assert m["velocity_jumps"] == 6651
    assert m["max_omega_dt"] == pytest.approx(0.70, abs=0.005) and m["warnings"]
    assert m["final_formation_spread"] < 1e-3


@pytest.mark.parametrize("label, final_point, avoids_at, within",
                         [("3-line", (1.1, 2.0), 16.1, 0.02), ("3-circle", (1.1, 0.0), 50.1, 0.01)])
def test_three_robot_cases_end_at_the_final_reference_point(label, final_point, avoids_at,
                                                            within) -> None:
    """Secs. 4.4.1 and 4.4.2 (README table): only r3 avoids, from t = 16.1 s on the line (the
    paper: around 18 s) and t = 50.1 s on the circle (the paper: around 53 s); the leader and
    the virtual centre end within 2 cm (line) and 1 cm (circle) of the final point."""
    name = bench.CASES[label][0]
    s, traj, m = run(name)
    assert s.robots[0].z == (0.0, 0.0)
    leader = s.index_of(s.leader)
    assert np.linalg.norm(traj.alpha[-1, leader] - final_point) < within
    assert np.linalg.norm(np.array(m["final_virtual_centre"]) - final_point) < within
    assert m["avoidance_activated"] == ["r3"]        # as reported in Secs. 4.4.1 and 4.4.2
    assert m["collisions"] == 0
    assert case(label)["first_avoid_s"]["r3"] == pytest.approx(avoids_at, abs=0.05)


def _random_connected_scenario(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 9))
    ids = [f"a{i}" for i in range(n)]
    edges = []
    for i in range(1, n):                          # a random spanning tree ...
        edges.append([ids[i], ids[int(rng.integers(0, i))], float(rng.uniform(0.5, 2.0))])
    for _ in range(int(rng.integers(0, n))):       # ... plus random extra edges
        i, j = rng.choice(n, 2, replace=False)
        if not any({ids[i], ids[j]} == {e[0], e[1]} for e in edges):
            edges.append([ids[i], ids[j], float(rng.uniform(0.5, 2.0))])
    angles = 2 * np.pi * np.arange(n) / n
    raw = copy.deepcopy(raw_config("paper-4-agents"))
    raw.update({
        "name": f"random-{seed}",
        "robots": [{"id": ids[i], "pose": [float(x) for x in rng.uniform(-2, 2, 2)]
                    + [float(rng.uniform(-np.pi, np.pi))],
                    "z": [float(3 * np.cos(a)), float(3 * np.sin(a))]}
                   for i, a in enumerate(angles)],
        "leader": ids[int(rng.integers(0, n))],
        "graph": {"edges": edges},
        "gains": {"gamma": 1.0, "lambda": 0.8, "k": 0.5},
        "duration": 60.0,
        "reference": {"kind": "circle", "radius": 2.0, "period": 120.0},
        "obstacles": [],
        "robot_security_distance": 0.01,
    })
    apply_override(raw, "controller.neighbour_velocity=exact", "test")
    return raw


@pytest.mark.parametrize("seed", range(6))
def test_theorem_1_on_random_connected_graphs(seed: int) -> None:
    """Without obstacles and with exact neighbour velocities (D5), formation and
    leader tracking errors go to zero on any connected graph with positive weights."""
    s = parse_scenario(_random_connected_scenario(seed))
    traj = simulate(s)
    m = compute_metrics(s, traj.arrays(), traj.wall_s)
    assert m["avoidance_activated"] == []           # the theorem's setting: no avoidance at all
    assert m["final_formation_spread"] < 1e-3
    assert m["leader_tracking_error_final"] < 1e-3


def test_delayed_velocities_leave_a_steady_lag() -> None:
    """D5: with one-step-old velocities the moving formation keeps a small lag that
    exact velocities remove."""
    raw = _random_connected_scenario(0)
    apply_override(raw, "controller.neighbour_velocity=delayed", "test")
    delayed = parse_scenario(raw)
    traj = simulate(delayed)
    m = compute_metrics(delayed, traj.arrays(), traj.wall_s)
    assert m["final_formation_spread"] > 1e-3
