"""The checker's robustness margins against closed forms, and the fault-free baseline."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CONFIGS
from orchestrator.experiments.baseline import Baseline, fault_free_baseline
from orchestrator.experiments.checker import (PROPERTY_NAMES, CheckOptions, check,
                                              robustness)
from orchestrator.experiments.gaps import smallest_gap
from protocol.scenario.loading import load_scenario

R = 0.2
"""paper-3-line's robot radius [m]."""


def _scenario(*overrides: str):
    return load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=40", "obstacles=[]",
                                                        *overrides])


def _arrays(s, xs: np.ndarray, spread: float = 0.0):
    """A synthetic run: robots at x = xs[t, i] on the x axis, virtual agents `spread` apart
    (robot 0 off the others by spread), commands still."""
    steps, n = xs.shape
    pose = np.zeros((steps, n, 3))
    pose[..., 0] = xs
    alpha_v = np.zeros((steps, n, 2))
    alpha_v[:, 0, 0] = spread * n / (n - 1)        # its distance from the mean is `spread`
    return {"t": np.arange(steps) * s.dt, "pose": pose, "alpha": pose[..., :2],
            "alpha_v": alpha_v, "cmd": np.zeros((steps, n, 2)),
            "cmd_applied": np.zeros((steps, n, 2)), "h": np.zeros((steps, n)),
            "clearance": np.ones((steps, n)), "reference": np.zeros((steps, 2)),
            "exact_rounds": np.ones(steps, int)}


def _far(s) -> np.ndarray:
    return np.tile(np.arange(len(s.robots)) * 3.0, (s.steps, 1))


def test_the_smallest_gap_between_two_robots_is_their_distance_minus_two_radii() -> None:
    s = _scenario()
    xs = _far(s)
    xs[:, 1] = xs[:, 0] + 1.0 + np.linspace(1.0, 0.0, s.steps)     # r2 closes in on r1 to 1 m
    arrays = _arrays(s, xs)
    gap = smallest_gap(s, arrays["pose"])
    assert gap.gap_m == pytest.approx(1.0 - 2 * R) and gap.step == s.steps - 1
    assert gap.between == "r1 and r2"
    assert robustness("no_collision", s, [], arrays) == pytest.approx(0.6)
    xs[-5:, 1] = xs[-5:, 0] + 0.3                                   # overlapping by 0.1 m
    (found,) = [p for p in check(s, [], _arrays(s, xs)) if p.name == "no_collision"]
    assert found.margin == pytest.approx(-0.1) and found.passed is False
    assert found.figure == 1                                         # one contact event


def test_the_gap_to_a_circle_and_a_polygon_is_to_their_boundary() -> None:
    s = _scenario("obstacles=[{kind: circle, center: [0.0, 2.0], radius: 0.5, sigma: 0.4}]")
    xs = _far(s)
    gap = smallest_gap(s, _arrays(s, xs)["pose"])
    assert gap.gap_m == pytest.approx(2.0 - 0.5 - R) and gap.between == "r1 and circle 0"
    square = "[[5.0, -1.0], [7.0, -1.0], [7.0, 1.0], [5.0, 1.0]]"
    s = _scenario(f"obstacles=[{{kind: polygon, vertices: {square}, sigma: 0.3}}]")
    xs[:, 2] = 6.5                  # r3 inside the square, 0.5 m from its nearest edge
    gap = smallest_gap(s, _arrays(s, xs)["pose"])
    assert gap.gap_m == pytest.approx(-0.5 - R) and gap.between == "r3 and polygon 0"
    xs[:, 2] = 7.9                  # outside, 0.9 m from the edge x = 7
    assert smallest_gap(s, _arrays(s, xs)["pose"]).gap_m == pytest.approx(0.9 - R)


def _fault(start: float, stop: float | None) -> list[dict]:
    """A network fault as a history holds it: the plan, then each edge of its window as an
    invoke and its ok (orchestrator/run/history.py window_edge; no end: open to the end)."""
    from orchestrator.run.history import window_edge
    what = {"event": "nemesis", "action": "network_fault", "fault": 0, "model": "loss"}
    return [{"event": "fault", "model": "loss", "start": start, "stop": stop},
            *window_edge(what, "start", start, round(start / 0.025)),
            *(window_edge(what, "end", stop, round(stop / 0.025)) if stop is not None else [])]


def test_fault_windows_come_from_the_ok_operations_only() -> None:
    from orchestrator.experiments.checker import fault_windows
    s = _scenario()
    history = _fault(5.0, 10.0)
    assert [e["type"] for e in history[1:]] == ["invoke", "ok", "invoke", "ok"]
    assert fault_windows(history, s) == [(5.0, 10.0)]
    invoked_only = [e for e in history if e.get("type") != "ok"]
    assert fault_windows(invoked_only, s) == []
    assert fault_windows(_fault(5.0, None), s) == [(5.0, 40.0)]


def _baseline(s, spread: float, worst_accel: float = 0.0) -> Baseline:
    t = np.arange(s.steps) * s.dt
    return Baseline(0.3, worst_accel, t, np.full(s.steps, spread))


def test_formation_holds_against_a_synthetic_spread_and_the_baselines_envelope() -> None:
    s = _scenario()
    arrays = _arrays(s, _far(s), spread=0.3)
    o = CheckOptions()
    # without a baseline: the bound is spread_threshold + formation_tolerance = 0.155 m
    assert robustness("formation_holds", s, [], arrays, o) == pytest.approx(0.155 - 0.3)
    # a baseline spread of 0.25 m: the bound is 0.25 + 0.105 m
    assert robustness("formation_holds", s, [], arrays, o, _baseline(s, 0.25)) == \
        pytest.approx(0.355 - 0.3)
    # a manoeuvre of the baseline, 2 s later than the run's: within the 5 s envelope
    spread = np.zeros(s.steps)
    spread[int(26 / s.dt):int(28 / s.dt)] = 0.8
    base = Baseline(0.3, 0.0, arrays["t"], spread)
    run = _arrays(s, _far(s), spread=0.0)
    run["alpha_v"][int(24 / s.dt):int(26 / s.dt), 0, 0] = 0.8 * 3 / 2
    assert robustness("formation_holds", s, [], run, o, base) > 0
    assert robustness("formation_holds", s, [], run, o, None) < 0
    # it judges a fault that lasts the whole run, where reconverges does not apply
    faulty = {p.name: p for p in check(s, _fault(0.0, None), arrays, o)}
    assert faulty["reconverges"].passed is None
    assert faulty["formation_holds"].passed is False


def test_reconverges_and_jump_margins_in_seconds_and_accelerations() -> None:
    s = _scenario()
    o = CheckOptions(reconverge_within=20.0)
    arrays = _arrays(s, _far(s), spread=1.0)
    arrays["alpha_v"][int(15 / s.dt):] = 0.0             # back at 15 s, the fault healed at 10
    margin = robustness("reconverges", s, _fault(5.0, 10.0), arrays, o)
    assert margin == pytest.approx(20.0 - 5.0, abs=s.dt)
    never = _arrays(s, _far(s), spread=1.0)
    assert robustness("reconverges", s, _fault(5.0, 10.0), never, o) == -20.0
    arrays["cmd_applied"][int(30 / s.dt):, 0, 0] = 0.1        # a jump of 0.1 m/s in one step
    worst = 0.1 / s.dt
    assert robustness("no_velocity_jump_outside_faults", s, [], arrays, o) == \
        pytest.approx(2.0 - worst)
    # a baseline that turns at 6.7 m/s^2 by itself: the limit is 6.7 + jump_tolerance
    base = _baseline(s, 0.0, worst_accel=6.7)
    assert robustness("no_velocity_jump_outside_faults", s, [], arrays, o, base) == \
        pytest.approx(6.7 + o.jump_tolerance - worst)


def test_every_margin_agrees_with_its_verdict_and_robustness_computes_one_property() -> None:
    s = _scenario()
    arrays = _arrays(s, _far(s), spread=0.3)
    arrays["alpha_v"][int(15 / s.dt):] = 0.0
    for history in (_fault(5.0, 10.0), [], _fault(0.0, None)):
        for p in check(s, history, arrays):
            assert robustness(p.name, s, history, arrays) == p.margin
            if p.margin is not None:
                assert p.passed == (p.margin >= 0), p
    assert set(PROPERTY_NAMES) >= {"no_collision", "clearance", "reconverges",
                                   "no_velocity_jump_outside_faults", "formation_holds"}
    with pytest.raises(KeyError, match="unknown property 'no_colision'"):
        robustness("no_colision", s, [], arrays)
    only = check(s, [], arrays, properties=("formation_holds",))
    assert [p.name for p in only] == ["formation_holds"]


def test_the_papers_fault_free_10_agent_run_passes_every_property() -> None:
    """The whole 180 s run (0.7 s in-process): with a loss of probability 0 from 30 s to 60 s
    (a fault window that changes nothing), every property applies (reconverges too) and
    passes against the baseline; held to the textbook bounds instead, the same run fails the
    jump check (6.7 m/s^2 at t = 136 s, in the avoidance of an obstacle, against 2)."""
    from engine.runner import simulate
    from orchestrator.run.history import in_process_history
    from orchestrator.run.nemesis import as_lines, in_process_ops
    s = load_scenario(CONFIGS / "paper-10-agents.yaml", [
        "faults=[{model: loss, probability: 0.0, kinds: [state], start: 30, stop: 60}]"])
    arrays = simulate(s).arrays()
    history = in_process_history(s, as_lines(in_process_ops(s)))
    base = fault_free_baseline(s)
    assert base.worst_accel == pytest.approx(6.70, abs=0.01)
    props = {p.name: p for p in check(s, history, arrays, baseline=base)}
    assert set(props) == {"no_collision", "clearance", "reconverges",
                          "no_velocity_jump_outside_faults", "formation_holds"}
    assert all(p.passed for p in props.values()), props
    assert all(p.margin is not None and p.margin >= 0 for p in props.values())
    textbook = {p.name: p for p in check(s, history, arrays)}
    assert textbook["no_velocity_jump_outside_faults"].passed is False
    assert textbook["no_velocity_jump_outside_faults"].figure == pytest.approx(6.70, abs=0.01)


@pytest.mark.parametrize("robots, steps", [(64, 2500), (100, 30)])
def test_the_gap_of_a_large_fleet_equals_a_brute_force_minimum(robots: int, steps: int) -> None:
    """64 robots over 2500 steps goes through the pairwise chunks (992 steps each); 100
    robots through a k-d tree per step: both against scipy's pdist at every step."""
    from types import SimpleNamespace

    from scipy.spatial.distance import pdist
    rng = np.random.default_rng(7)
    pose = rng.uniform(0.0, 30.0, size=(steps, robots, 3))
    s = SimpleNamespace(robot_radius=0.1, robot_ids=[f"r{i}" for i in range(robots)],
                        obstacles=())
    expected = min(pdist(pose[k, :, :2]).min() for k in range(steps)) - 0.2
    assert smallest_gap(s, pose).gap_m == pytest.approx(expected, abs=1e-12)


def test_the_spread_leaves_out_a_robot_the_world_has_lost() -> None:
    from orchestrator.experiments.baseline import formation_spread
    alpha_v = np.zeros((3, 3, 2))
    alpha_v[:, 2, 0] = 3.0                 # r3 stands 3 m off (its body where it was killed)
    live = np.array([[True, True, True], [True, True, False], [False, False, False]])
    np.testing.assert_allclose(formation_spread(alpha_v), [2.0, 2.0, 2.0])
    np.testing.assert_allclose(formation_spread(alpha_v, live), [2.0, 0.0, 0.0])
    alpha_v[1, 1, 0] = 1.0                 # the two live ones 1 m apart: 0.5 m from their mean
    np.testing.assert_allclose(formation_spread(alpha_v, live)[1], 0.5)
