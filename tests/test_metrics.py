"""Run metrics: velocity metrics on the applied commands, saturation, jump thresholds as
accelerations, old run folders."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CONFIGS
from engine.metrics import (ACCEL_JUMP_DEFAULT, ALPHA_JUMP_DEFAULT, SPREAD_WARNING,
                            STILL_WARNING, compute_metrics, summary_table,
                            jump_thresholds)
from engine.runner import simulate
from protocol.scenario.loading import load_scenario


def _still(s, steps: int) -> dict[str, np.ndarray]:
    """Robots standing far apart, no obstacle nearby; commands to be filled in."""
    n = len(s.robots)
    pose = np.zeros((steps, n, 3))
    pose[:, :, 0] = np.arange(n) * 3.0 + 50.0
    return {"t": np.arange(steps) * s.dt, "pose": pose, "alpha": pose[..., :2].copy(),
            "alpha_v": np.zeros((steps, n, 2)), "cmd": np.zeros((steps, n, 2)),
            "h": np.zeros((steps, n)), "clearance": np.ones((steps, n)),
            "reference": np.zeros((steps, 2)), "exact_rounds": np.ones(steps, int)}


def test_velocity_metrics_describe_the_applied_commands() -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml",
                      ["metrics.startup_window=0", "limits.omega_max=2", "limits.v_max=0.5"])
    arrays = _still(s, 10)
    arrays["cmd"][5:, 1, 1] = 40.0                 # the controller asks for 40 rad/s ...
    arrays["cmd_applied"] = np.clip(arrays["cmd"], [-0.5, -2.0], [0.5, 2.0])   # ... gets 2
    m = compute_metrics(s, arrays, 1.0)
    assert m["max_omega_dt"] == pytest.approx(2.0 * s.dt)
    assert m["max_dw"] == pytest.approx(2.0)
    assert m["saturation"] == {"v": {"r1": 0.0, "r2": 0.0, "r3": 0.0},
                               "omega": {"r1": 0.0, "r2": 0.5, "r3": 0.0}}
    assert not m["warnings"]


def test_an_old_run_folder_without_cmd_applied_is_read_with_a_warning() -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["metrics.startup_window=0",
                                                     "limits.omega_max=2"])
    arrays = _still(s, 10)
    arrays["cmd"][5:, 1, 1] = 40.0
    m = compute_metrics(s, arrays, 1.0)
    assert m["max_omega_dt"] == pytest.approx(2.0 * s.dt)     # clipped to the limit
    assert m["saturation"]["omega"]["r2"] == 0.5
    assert any("no cmd_applied" in w for w in m["warnings"])


def test_no_saturation_entry_without_limits() -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml")
    arrays = _still(s, 10)
    arrays["cmd_applied"] = arrays["cmd"]
    assert "saturation" not in compute_metrics(s, arrays, 1.0)


def test_the_default_jump_thresholds_are_the_old_per_step_ones_at_the_paper_dt() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    assert jump_thresholds(s.metrics) == (ACCEL_JUMP_DEFAULT, ALPHA_JUMP_DEFAULT)
    assert ACCEL_JUMP_DEFAULT * 0.025 == pytest.approx(0.05)
    assert ALPHA_JUMP_DEFAULT * 0.025 == pytest.approx(0.5)
    custom = load_scenario(CONFIGS / "paper-4-agents.yaml",
                           ["metrics.accel_jump_threshold=1.5",
                            "metrics.alpha_jump_threshold=12"])
    assert jump_thresholds(custom.metrics) == (1.5, 12.0)


@pytest.mark.parametrize("dt", [0.005, 0.025, 0.1])
def test_the_same_motion_counts_the_same_jumps_at_any_dt(dt: float) -> None:
    """A ramp of 1 m/s^2 (below 2 m/s^2) and one step of 1 m/s (above, at every dt): one jump
    per robot whatever the sampling period, although the per-step changes differ 20-fold."""
    s = load_scenario(CONFIGS / "paper-3-line.yaml", [f"dt={dt}", "duration=4",
                                                     "metrics.startup_window=0"])
    arrays = _still(s, s.steps)
    t = arrays["t"]
    v = 1.0 * np.minimum(t, 1.0) + np.where(t >= 2.0, 1.0, 0.0)
    arrays["cmd"][..., 0] = v[:, None]
    arrays["cmd_applied"] = arrays["cmd"]
    assert compute_metrics(s, arrays, 1.0)["velocity_jumps"] == len(s.robots)


def test_a_simulated_run_records_what_it_integrated() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml",
                      ["duration=20", "dt=0.05", "limits.omega_max=2", "limits.v_max=0.3"])
    run = simulate(s).arrays()
    applied = run["cmd_applied"]
    assert applied.shape == run["cmd"].shape
    np.testing.assert_array_equal(applied, np.clip(run["cmd"], [-0.3, -2.0], [0.3, 2.0]))
    m = compute_metrics(s, run, 1.0)
    assert m["max_omega_dt"] <= 2.0 * s.dt
    assert set(m["saturation"]) == {"v", "omega"}
    assert all(0.0 <= f <= 1.0 for fractions in m["saturation"].values()
               for f in fractions.values())


@pytest.mark.parametrize("name", ["paper-4-agents", "paper-10-agents"])
def test_the_paper_cases_reach_their_formation_and_follow_the_reference(name: str) -> None:
    s = load_scenario(CONFIGS / f"{name}.yaml")
    m = compute_metrics(s, simulate(s).arrays(), 1.0)
    assert m["warnings"] == []
    assert m["final_formation_spread"] < SPREAD_WARNING * m["formation_radius"]
    assert m["median_robot_still_s"] < STILL_WARNING * m["reference_moving_s"]
    assert m["reference_moving_s"] == pytest.approx(s.duration - s.metrics.startup_window,
                                                    abs=2 * s.dt)


def test_a_formation_that_never_formed_is_warned_with_what_was_measured() -> None:
    """paper-4-agents' final virtual agents pushed apart: r2's 0.5 m from where the others
    meet, a third of the formation's radius of 1.5 m; and the same run cut at 10 s, when it
    has not formed yet."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    arrays = dict(simulate(s).arrays())
    early = compute_metrics(s, {k: v[:400] for k, v in arrays.items() if k != "robots"}, 1.0)
    assert early["final_formation_spread"] > 0.5 and any(
        w.startswith("final formation spread") for w in early["warnings"])
    alpha_v = arrays["alpha_v"].copy()
    alpha_v[-1] = alpha_v[-1].mean(axis=0)
    alpha_v[-1, 1] += [0.5, 0.0]
    m = compute_metrics(s, {**arrays, "alpha_v": alpha_v}, 1.0)
    assert m["formation_radius"] == pytest.approx(1.5)
    assert m["final_formation_spread"] == pytest.approx(0.375)   # 0.5 less its share, 0.125
    (warning,) = m["warnings"]
    assert warning.startswith("final formation spread 0.375 m") and "25% of the formation's " \
        "radius 1.5 m" in warning and "over 10%" in warning
    assert f"warning: {warning}" in summary_table(m)


def test_a_fleet_that_stands_while_the_reference_moves_is_warned() -> None:
    """paper-10-agents with its robots' applied v zeroed for 40 s after the start-up window,
    past which the median robot stands 40 of 175 s (23 %, no warning), then 50 s (29 %)."""
    s = load_scenario(CONFIGS / "paper-10-agents.yaml")
    arrays = dict(simulate(s).arrays())
    t = arrays["t"]
    for seconds, warned in ((40.0, False), (50.0, True)):
        applied = arrays["cmd_applied"].copy()
        held = (t >= 10.0) & (t < 10.0 + seconds)
        applied[held, :, 0] = 0.0
        m = compute_metrics(s, {**arrays, "cmd_applied": applied}, 1.0)
        assert m["median_robot_still_s"] == pytest.approx(seconds, abs=2.0)
        said = [w for w in m["warnings"] if w.startswith("the median robot stood still")]
        assert bool(said) == warned, (seconds, m["warnings"])
    assert "applied |v| below 10% of the reference's speed" in said[0] and "over 25%" in said[0]
    assert f"of the {m['reference_moving_s']:.1f} s after the start-up window" in said[0]


def test_a_still_reference_asks_no_robot_to_move() -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml")
    m = compute_metrics(s, {**_still(s, 400), "cmd_applied": np.zeros((400, 3, 2))}, 1.0)
    assert m["reference_moving_s"] == 0.0 and m["warnings"] == []
