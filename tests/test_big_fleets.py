"""Outputs that scale with the fleet: the recording within its budget of points, figures that
read at any size (bands and named robots, not a line and a legend entry per robot)."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from matplotlib.collections import LineCollection, PolyCollection

from conftest import CONFIGS, ROOT
from engine.runner import simulate
from orchestrator.outputs.figures import FIGURE_ROBOTS, FIGURES
from orchestrator.outputs.recording_plan import (DEFAULT_POINTS, ENVELOPE_ROBOTS, LABEL_ROBOTS,
                                                 MAX_SCENES, plan_recording, trail_steps)
from orchestrator.outputs.results import write_recording_file
from protocol.measured import run_measured
from protocol.scenario.generators import GeneratorSpec, generate
from protocol.scenario.loading import load_scenario, parse_scenario


@pytest.mark.parametrize("name", ["paper-3-line", "paper-3-circle", "paper-4-agents",
                                  "paper-5-polygons", "paper-10-agents"])
def test_the_paper_cases_are_recorded_as_they_always_were(name: str) -> None:
    """Within the budget: a scene every steps // 1000 steps with a 5 s trail, a series per robot
    at every step, the robots labelled, the whole paths at every step; nothing said."""
    s = load_scenario(CONFIGS / f"{name}.yaml")
    plan = plan_recording(len(s.robots), s.steps, len(s.edges), s.dt)
    every = max(1, s.steps // MAX_SCENES)
    assert (plan.scene_every, plan.trail_points) == (every, int(5.0 / s.dt) // every + 1)
    assert plan.per_robot_series and plan.labels
    assert plan.series_every == plan.path_every == 1
    assert plan.points <= DEFAULT_POINTS and plan.decimated(trail_steps(s.dt)) == []


@pytest.mark.parametrize("robots", [10, 21, 51, 100, 1000, 10_000, 100_000])
@pytest.mark.parametrize("steps", [1, 400, 8000, 80_000])
def test_a_bounded_recording_stays_within_its_budget_at_any_size(robots: int,
                                                                 steps: int) -> None:
    plan = plan_recording(robots, steps, 2 * robots, 0.025)
    fixed = robots * 5 + 2 * 2 * robots + 1              # one scene at least is always kept
    assert plan.points <= max(DEFAULT_POINTS, fixed + plan.points - plan.scenes * fixed), plan
    assert plan.per_robot_series == (robots <= ENVELOPE_ROBOTS)
    assert plan.labels == (robots <= LABEL_ROBOTS)
    assert 1 <= plan.scenes <= max(1, steps)
    # the counted points are what the plan logs: the series, the whole paths, the scenes
    series = 6 * (robots if plan.per_robot_series else 6) + 2
    scene = robots * (5 + plan.labels + plan.trail_points) + 2 * 2 * robots + 1
    paths = len(np.unique(np.append(np.arange(0, steps, plan.path_every), steps - 1)))
    assert plan.points == series * -(-steps // plan.series_every) + robots * paths + \
        plan.scenes * scene
    full = plan_recording(robots, steps, 2 * robots, 0.025, budget=None)
    assert (full.scene_every, full.series_every, full.path_every) == (1, 1, 1)
    assert full.per_robot_series and full.points >= plan.points


def _ring_data(robots: int, duration: float) -> dict:
    return generate(GeneratorSpec("ring", robots, obstacles=2, duration=duration, seed=3))


def _ring(robots: int, duration: float):
    return parse_scenario(_ring_data(robots, duration))


def test_a_large_fleet_is_recorded_as_bands_and_named_robots_within_the_budget(
        tmp_path) -> None:
    from rerun.chunk import RrdReader
    s = _ring(60, 4.0)
    arrays = simulate(s).arrays()
    budget = 200_000
    plan = plan_recording(len(s.robots), len(arrays["t"]), len(s.edges), s.dt, budget)
    assert not plan.per_robot_series and not plan.labels and plan.points <= budget
    path = write_recording_file(tmp_path / "run.rrd", s, arrays, "big", plan)
    reader = RrdReader(str(path))
    paths = set(reader.store().schema().entity_paths())
    plotted = {p.split("/")[3] for p in paths if p.startswith("/plots/v/")}
    assert {"min", "median", "max"} <= plotted and len(plotted) <= 6, plotted
    assert "/world/map/labels" not in paths
    rows: dict[str, int] = {}
    for chunk in reader.stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/world/map/robots"] == plan.scenes
    assert rows["/plots/v/median"] == -(-len(arrays["t"]) // plan.series_every)
    full = write_recording_file(tmp_path / "full.rrd", s, arrays, "big",
                                plan_recording(len(s.robots), len(arrays["t"]), len(s.edges),
                                               s.dt, None))
    assert full.stat().st_size > 3 * path.stat().st_size


def test_a_fleet_sim_says_what_its_recording_left_out_and_full_keeps_it(tmp_path) -> None:
    config = tmp_path / "ring.yaml"
    from protocol.scenario.generators import scenario_yaml
    config.write_text(scenario_yaml(_ring_data(60, 3.0)))
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim", str(config),
                           "--out", str(out), "--no-figures", "--recording-points", "100000"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    said = re.search(r"recording: ([\d,]+) points within 100,000: (.*) \(--recording full "
                     r"keeps everything\)", done.stdout)
    assert said, done.stdout
    recorded = json.loads((out / "metrics.json").read_text())["recording"]
    assert recorded["budget_points"] == 100_000 and recorded["points"] <= 100_000
    assert said.group(2) == "; ".join(recorded["decimated"])
    assert "min / median / max over 60 robots" in said.group(2)
    full = subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim", str(config),
                           "--out", str(tmp_path / "full"), "--no-figures", "--recording",
                           "full", "--quiet"], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert full.returncode == 0, full.stderr
    recorded = json.loads((tmp_path / "full" / "metrics.json").read_text())["recording"]
    assert recorded["budget_points"] is None and recorded["decimated"] == ["robots not labelled"]
    assert (tmp_path / "full" / "recording.rrd").stat().st_size > \
        3 * (out / "recording.rrd").stat().st_size
    bad = subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim", str(config),
                          "--recording-points", "0"], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "--recording-points: must be at least 1" in bad.stderr


@pytest.fixture(scope="module")
def big_run():
    s = _ring(FIGURE_ROBOTS + 20, 6.0)
    return s, simulate(s).arrays()


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for legend in fig.legends for t in legend.get_texts()]


@pytest.mark.parametrize("name", ["consensus", "velocities"])
def test_a_large_fleets_series_are_a_band_with_the_median_and_named_robots(big_run,
                                                                           name) -> None:
    s, arrays = big_run
    fig = FIGURES[name](s, arrays)
    legend = _legend_texts(fig)
    assert f"min to max over {len(s.robots)} robots" in legend and "median" in legend
    named = [text for text in legend if re.match(r"r\d+ \(", text)]
    assert any(f"{s.leader} (leader" in text for text in named), legend
    assert 1 <= len(named) <= 3 and not set(legend) & set(s.robot_ids), legend
    from orchestrator.outputs.scene import Derived
    series = (Derived(s).consensus_error(arrays["alpha_v"]) if name == "consensus"
              else arrays.get("cmd_applied", arrays["cmd"]))
    for panel, ax in enumerate(fig.axes):
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)
                 and c.get_label().startswith("min to max")]
        assert len(bands) == 1
        # the band reaches the lowest and the highest value of any robot
        y = bands[0].get_paths()[0].vertices[:, 1]
        assert np.isclose(y.min(), series[..., panel].min())
        assert np.isclose(y.max(), series[..., panel].max())
        assert len(ax.get_lines()) <= 1 + 3 + 2 + 3    # median, named, limits, commanded


def test_a_large_fleets_paths_are_one_collection_coloured_by_index(big_run) -> None:
    s, arrays = big_run
    fig = FIGURES["trajectories"](s, arrays)
    legend = _legend_texts(fig)
    assert not set(legend) & set(s.robot_ids), legend
    for ax in fig.axes[:2]:
        (paths,) = [c for c in ax.collections if isinstance(c, LineCollection)]
        assert len(paths.get_segments()) == len(s.robots)
        assert list(paths.get_array()) == list(range(1, len(s.robots) + 1))
    assert any("robot index" in ax.get_xlabel() for ax in fig.axes[2:])  # the colour bar


def test_the_transition_of_a_large_fleet_counts_the_robots_avoiding(big_run) -> None:
    s, arrays = big_run
    h = arrays["h"].copy()
    h[100:140, :15] = np.linspace(0, 1, 40)[:, None]     # 15 robots avoid, more than a legend
    fig = FIGURES["transition"](s, {**arrays, "h": h})
    legend = _legend_texts(fig)
    assert "robots avoiding ($h > 0$)" in legend and not set(legend) & set(s.robot_ids)
    assert any(text.startswith("never avoided: ") and f"of {len(s.robots)} robots" in text
               for text in legend), legend


def test_a_measured_peak_is_the_commands_not_the_callers() -> None:
    """The caller holds 600 MB; a command that holds 150 MB measures as 150 MB, not 600 (a
    child started straight from here would report this process's peak)."""
    held = np.ones(75_000_000)                 # 600 MB, touched
    command = [sys.executable, "-c", "import numpy; a = numpy.ones(18_750_000); a.sum()"]
    measured = run_measured(command, timeout=120)
    assert measured.returncode == 0, measured.stderr
    assert 150e6 <= measured.peak_bytes <= 300e6, measured.peak_bytes
    failing = run_measured([sys.executable, "-c", "import sys; sys.exit(3)"], timeout=60)
    assert failing.returncode == 3
    del held


@pytest.mark.parametrize("robots, duration", [(10, None), (1000, 5.0), (10_000, 1.0)])
def test_the_memory_estimate_is_within_half_again_of_the_peak(tmp_path, robots: int,
                                                               duration: float | None) -> None:
    """What `fleet check` says a run needs, against the peak resident memory `fleet sim`
    reaches with its default outputs (its own, or its figure child's). A first run of the same
    file compiles whatever numba has not cached (in a fresh clone: their cache is keyed by the
    source's path), which takes far more memory than a run: the estimate is of a run."""
    from protocol.scenario.generators import scenario_yaml
    if duration is None:
        config = CONFIGS / "paper-10-agents.yaml"
    else:
        config = tmp_path / "ring.yaml"
        config.write_text(scenario_yaml(_ring_data(robots, duration)))
    checked = subprocess.run([sys.executable, "-m", "orchestrator.cli", "check", str(config)],
                             cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert checked.returncode == 0, checked.stderr
    said = re.search(r"a run needs ~([\d.]+) (MB|GB)", checked.stdout)
    assert said, checked.stdout
    estimate = float(said.group(1)) * (1e6 if said.group(2) == "MB" else 1e9)
    warm = subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim", str(config), "--out",
                           str(tmp_path / "warm"), "--quiet", "--no-recording", "--no-figures"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert warm.returncode == 0, warm.stderr
    # Measured through a small launcher: a child of this (large) pytest process would carry
    # this process's own peak into its ru_maxrss.
    measured = run_measured([sys.executable, "-m", "orchestrator.cli", "sim", str(config),
                             "--out", str(tmp_path / "run"), "--quiet"], cwd=ROOT, timeout=600)
    assert measured.returncode == 0, measured.stderr
    peak = measured.peak_bytes                  # the largest of the command and its child
    assert peak / 1.5 <= estimate <= 1.5 * peak, (estimate, peak)
