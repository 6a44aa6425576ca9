"""`fleet snapshot`: the dashboard's formation view of a run folder as a PNG, without a
display."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIGS, ROOT
from orchestrator.outputs.results import read_run
from orchestrator.outputs.scene import Derived, robot_colours


def fleet(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def paper_4_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("snapshot") / "paper-4-agents"
    done = fleet("sim", str(CONFIGS / "paper-4-agents.yaml"), "--out", str(out),
                 "--no-figures", "--no-recording", "--quiet")
    assert done.returncode == 0, done.stderr
    return out


def _pixels(path):
    from PIL import Image
    return np.asarray(Image.open(path).convert("RGB")).astype(int)


@pytest.mark.parametrize("at", [None, 100.0])
def test_snapshot_draws_the_robots_where_the_trajectory_has_them(paper_4_run, tmp_path,
                                                                  at) -> None:
    """At the end (no --at) and in the middle of the run: the PNG is written, and the
    picture's robots, virtual agents, control points and graph are the trajectory's at that
    time, each robot's disc in its dashboard colour on the PNG itself."""
    from orchestrator.outputs.snapshot import DPI, SIZE_IN, snapshot_figure, step_at
    png = tmp_path / "view.png"
    done = fleet("snapshot", str(paper_4_run), "--out", str(png),
                 *(["--at", str(at)] if at is not None else []))
    assert done.returncode == 0, done.stderr
    s, arrays = read_run(paper_4_run)
    k = step_at(arrays["t"], at)
    assert k == (len(arrays["t"]) - 1 if at is None else 4000)
    assert f"t = {arrays['t'][k]:.3f} s, step {k}" in done.stdout, done.stdout
    assert png.stat().st_size > 20_000
    image = _pixels(png)
    assert image.shape == (round(SIZE_IN * DPI), round(SIZE_IN * DPI), 3)

    fig = snapshot_figure(s, arrays, k)
    (ax,) = fig.axes
    drawn = {c.get_gid(): c for c in ax.collections}
    dv = Derived(s)
    pose = arrays["pose"][k]
    np.testing.assert_allclose(drawn["robots"].get_offsets(), pose[:, :2])
    np.testing.assert_allclose(drawn["virtual"].get_offsets(), arrays["alpha_v"][k])
    np.testing.assert_allclose(drawn["control_points"].get_offsets(), dv.alpha(pose))
    np.testing.assert_allclose(drawn["reference"].get_offsets(), [arrays["reference"][k]])
    assert len(drawn["graph"].get_segments()) == len(s.edges)
    assert len(drawn["security"].get_segments()) == len(s.obstacles)
    assert {t.get_text() for t in ax.texts} == set(s.robot_ids)
    fig.canvas.draw()
    height = image.shape[0]
    # half a radius to the side of each centre (off its heading, its control point ahead and
    # its trail behind): the robot's own colour, on the PNG
    side = np.stack([-np.sin(pose[:, 2]), np.cos(pose[:, 2])], -1) * (0.5 * s.robot_radius)
    for i, (x, y) in enumerate(ax.transData.transform(pose[:, :2] + side)):
        colour = image[int(round(height - y)), int(round(x))]
        assert np.abs(colour - robot_colours(len(s.robots))[i].astype(int)).max() <= 40, (
            s.robot_ids[i], colour)


def test_snapshots_at_two_times_differ(paper_4_run, tmp_path) -> None:
    for name, at in (("start.png", "0"), ("later.png", "50")):
        assert fleet("snapshot", str(paper_4_run), "--out", str(tmp_path / name), "--at",
                     at).returncode == 0
    assert (_pixels(tmp_path / "start.png") != _pixels(tmp_path / "later.png")).any(axis=-1) \
        .sum() > 1000


def test_snapshot_errors_are_one_line_with_exit_2(paper_4_run, tmp_path) -> None:
    (tmp_path / "folder").mkdir()
    cases = {
        (str(tmp_path / "no-such-run"), "--out", str(tmp_path / "a.png")):
            "not a run folder",
        (str(paper_4_run), "--out", str(tmp_path / "a.png"), "--at", "250"):
            "--at: 250 s is outside the run (0 to 199.975 s)",
        (str(paper_4_run), "--out", str(tmp_path / "a.png"), "--at", "-0.5"):
            "outside the run",
        (str(paper_4_run), "--out", str(tmp_path / "missing" / "a.png")): "no folder",
        (str(paper_4_run), "--out", str(tmp_path / "folder")): "is a folder",
    }
    for args, words in cases.items():
        done = fleet("snapshot", *args)
        assert done.returncode == 2, (args, done.stderr)
        assert done.stderr.startswith("fleet snapshot: error: ") and words in done.stderr, \
            done.stderr
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (tmp_path / "a.png").exists()
    done = fleet("snapshot", "--help")
    assert done.returncode == 0 and "--at SECONDS" in done.stdout and "--out PNG" in done.stdout
