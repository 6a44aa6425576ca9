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
    assert {"reference $m(t)$", "start (t = 0)", "obstacle", "security distance sigma"} <= legend
    assert any(text.startswith("end (t = ") for text in legend)
    assert set(s.robot_ids) <= legend


@pytest.mark.parametrize("name", ["tracking_error", "consensus", "velocities", "transition",
                                  "clearance"])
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


def test_robots_are_tab10_up_to_ten_tab20_up_to_twenty_then_viridis_by_index() -> None:
    from matplotlib import colormaps
    from orchestrator.outputs.scene import robot_colours

    def matplotlib_rgb(name: str, n: int) -> list[tuple[int, ...]]:
        return [tuple(round(255 * c) for c in rgb[:3]) for rgb in colormaps[name].colors[:n]]

    ten = robot_colours(10).astype(int)
    assert [tuple(c) for c in ten] == matplotlib_rgb("tab10", 10)
    apart = np.linalg.norm(ten[:, None] - ten[None], axis=-1)[np.triu_indices(10, 1)]
    assert apart.min() > 60             # r1 and r10 were two blues 58 apart in RGB
    assert [tuple(c) for c in robot_colours(4)] == matplotlib_rgb("tab10", 4)
    assert [tuple(c) for c in robot_colours(20)] == matplotlib_rgb("tab20", 20)
    many = robot_colours(300)
    expected = np.round(255 * colormaps["viridis"](np.linspace(0.0, 1.0, 300))[:, :3])
    assert many.shape == (300, 3) and many.dtype == np.uint8
    np.testing.assert_array_equal(many, expected)


def test_process_events_are_marked_on_the_paths(faulty_run) -> None:
    s, arrays = faulty_run
    fig = FIGURES["trajectories"](s, arrays)
    assert {"killed", "restarted"} <= _legend_texts(fig)
    killed = next(line for line in fig.axes[0].get_lines() if line.get_label() == "killed")
    k = round(1.0 / s.dt)                      # r2 killed at 1 s: where its control point was
    from orchestrator.outputs.scene import Derived
    np.testing.assert_allclose(killed.get_xydata()[0],
                               Derived(s).alpha(arrays["pose"])[k, s.index_of("r2")])


def test_the_transition_is_zoomed_on_its_first_activations() -> None:
    """Each h pulse lasts about the ramp time on a long axis: the figure draws the first
    activations in panels of a few ramps, where the smooth rise can be seen."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=60"])
    arrays = simulate(s).arrays()
    fig = FIGURES["transition"](s, arrays)
    whole, zooms = fig.axes[0], fig.axes[1:]
    assert 1 <= len(zooms) <= 4
    for ax in zooms:
        low, high = ax.get_xlim()
        assert high - low < 9 * s.transition_time       # seconds, not the whole run
        (line,) = ax.get_lines()
        h = line.get_ydata()
        assert h[0] == 0.0 and h.max() > 0.5 and np.all(np.abs(np.diff(h)) < 0.2)
        assert h[-1] == 0.0 or high - low > 8 * s.transition_time    # the whole pulse
    drawn = {line.get_label() for line in whole.get_lines()}
    never = [rid for i, rid in enumerate(s.robot_ids) if not np.any(arrays["h"][:, i] > 0)]
    assert not drawn & set(never)
    if never:
        assert any(t.startswith("never avoided: ") for t in _legend_texts(fig))


def test_velocities_are_fitted_after_the_start_up_spike() -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=20"])
    arrays = dict(simulate(s).arrays())
    applied = arrays["cmd_applied"].copy()
    applied[:5, 0, 0] = 50.0                            # a start-up spike far above the rest
    arrays["cmd_applied"] = applied
    fig = FIGURES["velocities"](s, arrays)
    rest = np.abs(applied[arrays["t"] >= 1.0, :, 0]).max()
    assert fig.axes[0].get_ylim()[1] == pytest.approx(1.15 * rest)
    assert "start-up reaches |50|" in fig.get_suptitle()


@pytest.mark.parametrize("fmt", ["svg", "pdf"])
def test_fleet_report_writes_vector_figures(tmp_path, fmt: str) -> None:
    import subprocess
    import sys
    from conftest import ROOT
    run = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim",
                           str(CONFIGS / "paper-3-line.yaml"), "--set", "duration=3", "--out",
                           str(run), "--no-recording", "--no-figures", "--quiet"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    report = subprocess.run([sys.executable, "-m", "orchestrator.cli", "report", str(run),
                             "--format", fmt, "--dpi", "200"], cwd=ROOT, capture_output=True,
                            text=True, timeout=120)
    assert report.returncode == 0, report.stderr
    written = sorted(p.name for p in (run / "figures").iterdir())
    assert written == sorted(f"{name}.{fmt}" for name in FIGURES)
    head = (run / "figures" / f"trajectories.{fmt}").read_bytes()[:64]
    assert head.startswith(b"%PDF") if fmt == "pdf" else b"<svg" in head or b"<?xml" in head
    bad = subprocess.run([sys.executable, "-m", "orchestrator.cli", "report", str(run),
                          "--dpi", "5"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--dpi" in bad.stderr


@pytest.mark.parametrize("name", list(FIGURES))
def test_no_legend_covers_a_plot_and_the_maths_is_typeset(faulty_run, name) -> None:
    """Every legend lies beside the plots (its box meets no axes' box once drawn), and the
    labels that carry maths are mathtext that renders (matplotlib parses it on draw)."""
    from matplotlib.mathtext import MathTextParser
    s, arrays = faulty_run
    fig = FIGURES[name](s, arrays)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_window_extent(renderer) for ax in fig.axes]
    for legend in fig.legends + [ax.get_legend() for ax in fig.axes if ax.get_legend()]:
        box = legend.get_window_extent(renderer)
        assert not any(box.overlaps(other) for other in boxes), (name, box)
    texts = [fig.get_suptitle()] + [t for ax in fig.axes
                                    for t in (ax.get_title(), ax.get_ylabel(), ax.get_xlabel())]
    maths = [t for t in texts if t.count("$") >= 2]
    parser = MathTextParser("agg")
    for text in maths:
        parser.parse(text)                   # raises on a formula mathtext cannot typeset
    expected = {"consensus": r"\sum_j", "velocities": r"\omega", "transition": "$h$",
                "trajectories": r"\alpha", "tracking_error": r"\alpha",
                "clearance": r"\sigma"}[name]
    assert any(expected in t for t in maths), (name, maths)
