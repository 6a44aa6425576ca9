"""The paper's scenarios run in-process, against the paper's reported outcomes and
PAPER-NOTES' measured figures."""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest

from conftest import CONFIGS, raw_config
from protocol.scenario_file import apply_override, load_scenario
from orchestrator.metrics import compute_metrics
from orchestrator.reference_runner import simulate
from protocol.scenario import parse_scenario


@functools.lru_cache(maxsize=None)
def run(name: str, *overrides: str):
    s = load_scenario(CONFIGS / f"{name}.yaml", list(overrides))
    traj = simulate(s)
    return s, traj, compute_metrics(s, traj.arrays(), traj.wall_s)


def test_ten_agents_end_in_formation_at_5_minus_1() -> None:
    _, _, m = run("paper-10-agents")
    assert np.hypot(m["final_virtual_centre"][0] - 5.0, m["final_virtual_centre"][1] + 1.0) < 0.05
    assert m["final_formation_spread"] < 0.02
    assert m["avoidance_activated"] == [f"r{i}" for i in range(1, 11)]
    assert m["collisions"] == 0


def _longest_stretch(mask: np.ndarray, dt: float) -> float:
    best = current = 0
    for flag in mask:
        current = current + 1 if flag else 0
        best = max(best, current)
    return best * dt


def test_release_rule_frees_the_ten_agent_leader() -> None:
    """PAPER-NOTES 3: releasing only when rho > sigma holds the leader on the column at
    (-1, 5.3): the task regulates rho to sigma, so it never lets go by itself. With this graph the
    formation eventually drags it off after about 20 s, onto other obstacles, and the run never
    recovers. The inward rule lets the leader pass and the formation ends at its target."""
    s, inward, inward_m = run("paper-10-agents")
    _, paper, paper_m = run("paper-10-agents", "controller.release=paper")
    leader = s.index_of("r1")
    column = np.array([-1.0, 5.3])
    on_column_paper = np.linalg.norm(paper.alpha[:, leader] - column, axis=1) < 0.6 + 0.02
    on_column_inward = np.linalg.norm(inward.alpha[:, leader] - column, axis=1) < 0.6 + 0.02
    assert _longest_stretch(on_column_paper, s.dt) > 15.0
    assert _longest_stretch(on_column_inward, s.dt) < 8.0
    late = inward.t >= 60.0
    assert (paper.h[late, leader] == 1.0).mean() > 0.5     # held by the avoidance task
    assert (inward.h[late, leader] == 1.0).mean() < 0.05
    assert paper_m["leader_tracking_error_final"] > 1.0
    assert inward_m["leader_tracking_error_final"] < 0.01


def test_four_agent_transition_is_continuous_and_literal_jumps() -> None:
    _, _, cont = run("paper-4-agents")
    _, _, lit = run("paper-4-agents", "controller.transition=literal")
    assert cont["max_dv"] <= 0.01
    assert lit["max_dv"] >= 5 * cont["max_dv"]
    assert cont["velocity_jumps"] == 0
    assert cont["collisions"] == 0


@pytest.mark.parametrize("name, final_point", [("paper-3-line", (1.1, 2.0)),
                                               ("paper-3-circle", (1.1, 0.0))])
def test_three_robot_cases_end_at_the_final_reference_point(name, final_point) -> None:
    s, traj, m = run(name)
    assert s.robots[0].z == (0.0, 0.0)
    leader = s.index_of(s.leader)
    assert np.linalg.norm(traj.alpha[-1, leader] - final_point) < 0.03
    assert np.linalg.norm(np.array(m["final_virtual_centre"]) - final_point) < 0.03
    assert m["avoidance_activated"] == ["r3"]        # as reported in Secs. 4.4.1 and 4.4.2
    assert m["collisions"] == 0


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
    """Without obstacles and with exact neighbour velocities (PAPER-NOTES 5), formation and
    leader tracking errors go to zero on any connected graph with positive weights."""
    s = parse_scenario(_random_connected_scenario(seed))
    traj = simulate(s)
    m = compute_metrics(s, traj.arrays(), traj.wall_s)
    assert m["avoidance_activated"] == []           # the theorem's setting: no avoidance at all
    assert m["final_formation_spread"] < 1e-3
    assert m["leader_tracking_error_final"] < 1e-3


def test_delayed_velocities_leave_a_steady_lag() -> None:
    """PAPER-NOTES 5: with one-step-old velocities the moving formation keeps a small lag that
    exact velocities remove."""
    raw = _random_connected_scenario(0)
    apply_override(raw, "controller.neighbour_velocity=delayed", "test")
    delayed = parse_scenario(raw)
    traj = simulate(delayed)
    m = compute_metrics(delayed, traj.arrays(), traj.wall_s)
    assert m["final_formation_spread"] > 1e-3
