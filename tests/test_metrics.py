"""Run metrics: velocity metrics on the applied commands, saturation, jump thresholds as
accelerations, old run folders."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CONFIGS
from engine.metrics import (ACCEL_JUMP_DEFAULT, ALPHA_JUMP_DEFAULT, compute_metrics,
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
