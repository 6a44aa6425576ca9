"""Run figures, read back from the matplotlib objects: labelled axes with units, a legend for
every series, fault windows shaded."""

from __future__ import annotations

import re

import numpy as np
import pytest
from matplotlib.figure import Figure

from conftest import CONFIGS
from orchestrator.outputs.figures import FIGURES, fault_spans, write_figures
from engine.runner import simulate
from protocol.scenario.loading import load_scenario

UNIT = re.compile(r"\[[^\]]+\]")
FAULTY = ["duration=6", "on_robot_loss.action=continue", "limits.omega_max=0.3",
          "process_events=[{action: kill, robot: r2, at: 1}, "
          "{action: restart, robot: r2, at: 2.5}]",
          "faults=[{model: loss, probability: 0.2, kinds: [state], start: 0.5, stop: 3}]"]


@pytest.fixture(scope="module")
def faulty_run():
    s = load_scenario(CONFIGS / "paper-3-line.yaml", FAULTY)
    return s, simulate(s).arrays()


def _legend_texts(fig: Figure) -> set[str]:
    texts = {t.get_text() for legend in fig.legends for t in legend.get_texts()}
    for ax in fig.axes:
        if ax.get_legend() is not None:
            texts |= {t.get_text() for t in ax.get_legend().get_texts()}
    return texts


def _series_labels(ax) -> list[str]:
    return [line.get_label() for line in ax.get_lines() if not line.get_label().startswith("_")]


@pytest.mark.parametrize("name", list(FIGURES))
def test_every_axis_is_labelled_with_units_and_every_series_is_in_a_legend(faulty_run,
                                                                            name) -> None:
    s, arrays = faulty_run
    fig = FIGURES[name](s, arrays)
    assert isinstance(fig, Figure)
    legend = _legend_texts(fig)
    bottom = [ax for ax in fig.axes if ax.get_subplotspec().is_last_row()]
    for ax in fig.axes:
        assert UNIT.search(ax.get_ylabel()), (name, ax.get_ylabel())
        assert ax.get_title() or fig.get_suptitle(), name
        labels = _series_labels(ax)
        if len(labels) > 1:
            assert set(labels) <= legend, (name, set(labels) - legend)
    for ax in bottom:
        assert UNIT.search(ax.get_xlabel()), (name, ax.get_xlabel())


def test_the_trajectory_legend_explains_markers_and_security_circles(faulty_run) -> None:
    s, arrays = faulty_run
    legend = _legend_texts(FIGURES["trajectories"](s, arrays))
    assert {"reference m(t)", "start (t = 0)", "obstacle", "security distance sigma"} <= legend
    assert any(text.startswith("end (t = ") for text in legend)
    assert set(s.robot_ids) <= legend


@pytest.mark.parametrize("name", ["tracking_error", "consensus", "velocities", "transition"])
def test_fault_windows_and_time_away_are_shaded(faulty_run, name) -> None:
    s, arrays = faulty_run
    fig = FIGURES[name](s, arrays)
    spans = fault_spans(s)
    assert [(sp.start, sp.stop) for sp in spans] == [(0.5, 3.0), (1.0, 2.5)]
    for ax in fig.axes:
        shaded = sorted((round(p.get_x(), 6), round(p.get_x() + p.get_width(), 6))
                        for p in ax.patches)
        assert shaded == [(0.5, 3.0), (1.0, 2.5)], (name, shaded)
    legend = _legend_texts(fig)
    assert "fault: loss(probability=0.2) on state" in legend and "r2 killed" in legend


def test_velocities_show_the_applied_commands_and_the_commanded_where_they_differ(
        faulty_run) -> None:
    s, arrays = faulty_run
    fig = FIGURES["velocities"](s, arrays)
    omega = fig.axes[1]
    robots = {line.get_label(): line for line in omega.get_lines()}
    np.testing.assert_array_equal(robots["r1"].get_ydata(), arrays["cmd_applied"][:, 0, 1])
    assert np.abs(robots["r1"].get_ydata()).max() <= 0.3
    assert {"commanded", "actuator limit"} <= _legend_texts(fig)


def test_a_clean_run_has_no_shading_and_write_figures_writes_every_png(tmp_path) -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=3"])
    arrays = simulate(s).arrays()
    assert not FIGURES["transition"](s, arrays).axes[0].patches
    old = {k: v for k, v in arrays.items() if k != "cmd_applied"}   # an old run folder
    paths = write_figures(s, old, tmp_path / "figures")
    assert sorted(p.name for p in paths) == sorted(f"{name}.png" for name in FIGURES)
    assert all(p.stat().st_size > 10_000 for p in paths)
