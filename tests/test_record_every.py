"""`fleet sim --record-every K`: the trajectory keeps every K-th step, bit for bit the full run's
rows, and the metrics are still those of every step."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIGS, ROOT
from engine.metrics import RunningMetrics, applied_commands, compute_metrics
from engine.runner import simulate
from protocol.scenario.loading import load_scenario

LOSS = ["faults=[{model: loss, probability: 0.3, kinds: [state, cmd], start: 1, stop: 4}]",
        "duration=8"]


@pytest.mark.parametrize("name, overrides, every", [
    ("paper-5-polygons", [], 7),                       # collisions: 5
    ("paper-4-agents", ["duration=20", "limits.omega_max=0.5", "limits.v_max=0.2"], 10),
    ("paper-3-line", LOSS, 3),                         # faults: every step kept, then thinned
    ("paper-3-line", ["duration=1"], 1000),            # K beyond the run: step 0 only
])
def test_thinned_runs_keep_the_full_rows_and_every_steps_metrics(name, overrides, every) -> None:
    s = load_scenario(CONFIGS / f"{name}.yaml", overrides)
    full = simulate(s)
    thin = simulate(s, record_every=every)
    for key, array in full.arrays().items():
        expected = array if key == "robots" else array[::every]
        assert thin.arrays()[key].tobytes() == expected.tobytes(), key
    whole = compute_metrics(s, full.arrays(), 1.0)
    assert compute_metrics(s, thin.arrays(), 1.0, thin.running) == whole


def test_running_metrics_in_pieces_of_any_size_are_the_whole_runs() -> None:
    s = load_scenario(CONFIGS / "paper-5-polygons.yaml", ["limits.omega_max=1.0"])
    arrays = simulate(s).arrays()
    whole = compute_metrics(s, arrays, 1.0)
    applied, _ = applied_commands(s, arrays)
    rng = np.random.default_rng(0)
    cuts = np.sort(rng.choice(np.arange(1, len(arrays["t"])), 12, replace=False))
    running = RunningMetrics(s)
    for a, b in zip([0, *cuts], [*cuts, len(arrays["t"])]):
        running.add({**{k: v[a:b] for k, v in arrays.items() if k != "robots"},
                     "applied": applied[a:b]})
    assert whole["collisions"] > 0 and whole["saturation"]["omega"]
    assert compute_metrics(s, arrays, 1.0, running) == whole


def test_fleet_sim_record_every(tmp_path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    config = str(CONFIGS / "paper-5-polygons.yaml")
    for name, extra in (("full", []), ("thin", ["--record-every", "10"])):
        result = subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim", config,
                                 "--out", str(tmp_path / name), "--quiet", "--no-figures",
                                 "--no-recording", *extra], capture_output=True, text=True,
                                timeout=300, env=env, cwd=tmp_path)
        assert result.returncode == 0, result.stderr
    metrics = [json.loads((tmp_path / name / "metrics.json").read_text())
               for name in ("full", "thin")]
    assert metrics[1].pop("recorded_every_steps") == 10
    for m in metrics:
        del m["wall_s"], m["real_time_factor"]
    assert metrics[0] == metrics[1]
    with np.load(tmp_path / "full" / "trajectory.npz") as full, \
            np.load(tmp_path / "thin" / "trajectory.npz") as thin:
        assert np.array_equal(thin["pose"], full["pose"][::10])
        assert np.array_equal(thin["t"], full["t"][::10])


@pytest.mark.parametrize("name, overrides, every", [
    ("paper-4-agents", [], 1),                         # 8000 steps: four calls of the loop
    ("paper-4-agents", ["duration=60", "limits.omega_max=0.5",
                        "controller.neighbour_velocity=exact"], 9),
    ("paper-5-polygons", ["duration=20"], 1),          # contacts and obstacles
    ("paper-10-agents", ["duration=20"], 4),
])
def test_the_many_steps_kernel_equals_one_call_per_step(name, overrides, every) -> None:
    """A run without faults or a range finder takes many steps per compiled call; every other
    run takes one call per step (`simulate(stepwise=True)` makes a calm run do so too)."""
    s = load_scenario(CONFIGS / f"{name}.yaml", overrides)
    loop, stepwise = simulate(s, record_every=every), simulate(s, record_every=every,
                                                               stepwise=True)
    for key, array in stepwise.arrays().items():
        assert loop.arrays()[key].tobytes() == array.tobytes(), key
    assert compute_metrics(s, loop.arrays(), 1.0, loop.running) == \
        compute_metrics(s, stepwise.arrays(), 1.0, stepwise.running)
