"""Every figure at 4, 10, 1000 and 10,000 robots, read back from the drawn matplotlib objects:
every text inside the canvas, no legend over a plot, time axes over the whole run, markers that
shrink with the fleet; the transition's zooms hold whole pulses; the clearance figure draws what
the poses say."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

from conftest import CONFIGS
from engine.runner import simulate
from orchestrator.outputs.figures import (FIGURES, MARKED_ROBOTS, envelope, gap_rows,
                                          marker_size, obstacle_clearance, pulse_end)
from orchestrator.outputs.scene import Derived
from protocol.scenario.generators import GeneratorSpec, generate
from protocol.scenario.loading import load_scenario, parse_scenario

TIME_FIGURES = ["tracking_error", "consensus", "velocities", "transition", "clearance"]
FLEETS = ["4", "10", "1000", "10000"]


@pytest.fixture(scope="module", params=FLEETS)
def fleet(request):
    """(scenario, arrays): the paper's 4 and 10 agents, and rings of 1000 (8 s) and 10,000
    robots (2 s, every 10th step recorded) with two obstacles."""
    if request.param == "4":
        s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=80"])
        return s, simulate(s).arrays()
    if request.param == "10":
        s = load_scenario(CONFIGS / "paper-10-agents.yaml")
        return s, simulate(s).arrays()
    robots, duration, every = {"1000": (1000, 8.0, 4), "10000": (10_000, 2.0, 10)}[request.param]
    s = parse_scenario(generate(GeneratorSpec("ring", robots, obstacles=2, duration=duration,
                                              seed=3)))
    return s, simulate(s, record_every=every).arrays()


def _inside(box, canvas) -> bool:
    return (box.x0 >= canvas.x0 - 1 and box.x1 <= canvas.x1 + 1 and box.y0 >= canvas.y0 - 1
            and box.y1 <= canvas.y1 + 1)


@pytest.mark.parametrize("name", list(FIGURES))
def test_every_text_is_inside_the_canvas_and_no_legend_covers_a_plot(fleet, name) -> None:
    s, arrays = fleet
    fig = FIGURES[name](s, arrays)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    canvas = fig.bbox
    # each plot with its drawn tick labels, axis labels, title and texts (a colour bar too)
    outside = [(ax.get_ylabel() or ax.get_title(), tuple(np.round(box.extents)))
               for ax in fig.axes if not _inside(box := ax.get_tightbbox(renderer), canvas)]
    outside += [(text.get_text(), tuple(np.round(text.get_window_extent(renderer).extents)))
                for text in fig.texts if text.get_text() and not _inside(
                    text.get_window_extent(renderer), canvas)]
    outside += [("legend", tuple(np.round(legend.get_window_extent(renderer).extents)))
                for legend in fig.legends if not _inside(legend.get_window_extent(renderer),
                                                         canvas)]
    assert not outside, (name, len(s.robots), outside)
    assert fig.legends, name
    plots = [ax.get_window_extent(renderer) for ax in fig.axes]
    for legend in fig.legends:
        box = legend.get_window_extent(renderer)
        assert canvas.x0 <= box.x0 and box.x1 <= canvas.x1, (name, box)
        assert not any(box.overlaps(plot) for plot in plots), (name, box)
        for entry in legend.get_texts():          # each entry whole, inside its legend
            inner = entry.get_window_extent(renderer)
            assert box.x0 <= inner.x0 and inner.x1 <= box.x1, (name, entry.get_text())


@pytest.mark.parametrize("name", TIME_FIGURES)
def test_time_axes_span_the_whole_run(fleet, name) -> None:
    """0 to the scenario's duration (the 1000-robot ring's transition was drawn over 0 to 1:
    nothing had avoided, so nothing set the range)."""
    s, arrays = fleet
    fig = FIGURES[name](s, arrays)
    whole = [fig.axes[0]] if name == "transition" else [ax for ax in fig.axes
                                                        if ax.get_subplotspec() is not None]
    for ax in whole:
        assert ax.get_xlim() == pytest.approx((0.0, s.duration)), (name, ax.get_xlim())
    assert any(ax.get_xlabel() == "t [s]" for ax in fig.axes), name


def test_start_and_end_markers_shrink_and_thin_out_with_the_fleet(fleet) -> None:
    s, arrays = fleet
    n = len(s.robots)
    fig = FIGURES["trajectories"](s, arrays)
    for ax in fig.axes[:2]:
        marks = [line for line in ax.get_lines()
                 if line.get_label().startswith(("start (", "end ("))]
        assert len(marks) == 2
        for line in marks:
            assert line.get_markersize() == marker_size(n)
            assert len(line.get_xdata()) == (n if n <= MARKED_ROBOTS else
                                             len(range(0, n, -(-n // MARKED_ROBOTS))))
            assert len(line.get_xdata()) <= MARKED_ROBOTS or n <= MARKED_ROBOTS
    assert marker_size(4) == marker_size(10) == 6.0
    assert marker_size(1000) < 2.0 and marker_size(10_000) == marker_size(1000)


def test_the_clearance_figure_draws_the_obstacle_clearance_and_the_smallest_gap(fleet) -> None:
    s, arrays = fleet
    fig = FIGURES["clearance"](s, arrays)
    n = len(s.robots)
    assert len(fig.axes) == 2 and s.obstacles
    clear = obstacle_clearance(s, Derived(s).alpha(arrays["pose"]))
    # never below the trajectory's clearance, the same least distance - sigma over the
    # obstacles and the other robots
    assert np.all(clear >= arrays["clearance"] - 1e-9)
    top, bottom = fig.axes
    if n <= 10:
        lines = {line.get_label(): line for line in top.get_lines()}
        np.testing.assert_allclose(lines[s.robot_ids[0]].get_ydata(),
                                   envelope(arrays["t"], clear[:, 0])[1])
    else:
        (band,) = [c for c in top.collections if c.get_label().startswith("min to max")]
        y = band.get_paths()[0].vertices[:, 1]
        assert np.isclose(y.min(), clear.min()) and np.isclose(y.max(), clear.max())
    (gap,) = [line for line in bottom.get_lines()
              if line.get_label() == "smallest gap between robots"]
    xy = arrays["pose"][:, :, :2]
    rows = range(len(xy)) if n <= 10 else (0, len(xy) // 2, len(xy) - 1) if n <= 1000 else ()
    for k in rows:                  # every pair's centre distance minus two radii, by brute force
        d = np.linalg.norm(xy[k, :, None] - xy[k, None], axis=-1)[np.triu_indices(n, 1)]
        brute = d.min() - 2 * s.robot_radius
        if n <= 10:
            assert brute >= np.min(gap.get_ydata()) - 1e-12
        else:
            assert gap.get_ydata()[k] == pytest.approx(brute, abs=1e-12)
    if n <= 10:                     # the envelope keeps the least
        assert np.min(gap.get_ydata()) == pytest.approx(min(
            np.linalg.norm(xy[k, :, None] - xy[k, None], axis=-1)[np.triu_indices(n, 1)].min()
            for k in range(len(xy))) - 2 * s.robot_radius, abs=1e-12)
    for ax in fig.axes:                      # the zero line
        assert any(np.all(np.asarray(line.get_ydata()) == 0.0) for line in ax.get_lines())


def test_the_clearance_figure_marks_contacts_and_entries_into_a_security_distance() -> None:
    """Two robots driven into each other and into a column: the contacts are marked where the
    bodies meet, and the entry into the column's sigma where the clearance crosses 0."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=2"])
    arrays = dict(simulate(s).arrays())
    pose = arrays["pose"].copy()
    steps = len(pose)
    column = s.obstacles[0]
    a, b = 0, 1
    pose[:, b, :2] = pose[:, a, :2] + np.linspace(1.0, 0.1, steps)[:, None] * [1.0, 0.0]
    pose[-10:, 2, :2] = np.array(column.center) - [s.control_point_distance, 0.0]
    pose[-10:, 2, 2] = 0.0
    arrays["pose"] = pose
    fig = FIGURES["clearance"](s, arrays)
    top, bottom = fig.axes
    marks = {line.get_label(): line for ax in fig.axes for line in ax.get_lines()}
    touching = np.flatnonzero(np.linalg.norm(pose[:, b, :2] - pose[:, a, :2], axis=-1)
                              < 2 * s.robot_radius)
    contact = [line for line in bottom.get_lines() if line.get_label() ==
               "contact (bodies touch)"]
    assert contact and arrays["t"][touching[0]] in contact[0].get_xdata()
    assert np.all(contact[0].get_ydata() < 0.0)
    # a large fleet's gaps at some rows only: still at the row the bodies met
    rows, gap, touched = gap_rows(s, pose, positions=4 * 10)
    assert len(rows) < steps // 5 and touching[0] in rows and touching[0] in touched
    assert gap[list(rows).index(touching[0])] < 0.0
    entered = marks["enters a security distance (clearance < 0)"]
    assert arrays["t"][steps - 10] in entered.get_xdata()
    assert any(line.get_label() == "contact (bodies touch)" for line in top.get_lines())


def test_each_zoom_holds_a_whole_pulse_of_the_ten_agents() -> None:
    """Each zoomed activation of paper-10-agents starts before h leaves 0 and ends after it is
    back at 0 (or at the run's end): a whole ramp up and down (the first two pulses last about
    7.5 s, longer than the 8 ramps the zooms once stopped at)."""
    s = load_scenario(CONFIGS / "paper-10-agents.yaml")
    arrays = simulate(s).arrays()
    t, h = arrays["t"], arrays["h"]
    fig = FIGURES["transition"](s, arrays)
    zooms = fig.axes[1:]
    assert len(zooms) == 4
    longest = 0.0
    for ax in zooms:
        low, high = ax.get_xlim()
        (line,) = ax.get_lines()
        x, y = line.get_xdata(), line.get_ydata()
        assert low <= x[0] and x[-1] <= high + 1e-9
        assert y[0] == 0.0 and y.max() > 0.99          # from 0, all the way up
        rise = np.flatnonzero(y > 0.0)[0]
        back = np.flatnonzero((np.arange(len(y)) > rise) & (y == 0.0))
        start = float(x[rise])
        end = x[back[0]] if len(back) else x[-1]
        assert len(back) or x[-1] == t[-1], ax.get_title()     # back at 0, or the run's end
        assert end == pytest.approx(pulse_end(t, h[:, _robot(s, ax)], start))
        assert np.all(np.abs(np.diff(y)) < 0.2)          # smooth: no jump in a step
        longest = max(longest, end - start)
    assert longest > 8 * s.transition_time


def _robot(s, ax) -> int:
    return s.index_of(ax.get_title().split()[0])


@pytest.mark.parametrize("rows", [0, 1])
def test_a_run_interrupted_before_its_second_row_still_has_every_figure(rows: int) -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=1"])
    arrays = {k: v[:rows] if k != "robots" else v for k, v in simulate(s).arrays().items()}
    for name, build in FIGURES.items():
        fig = build(s, arrays)
        fig.canvas.draw()
        assert fig.legends, name
