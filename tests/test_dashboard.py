"""Recordings, figures and the live web dashboard in a real (headless) browser."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from browser import DRAWN_COLOURS, check_viewer
from conftest import CONFIGS, ROOT, wait_for
from orchestrator.run.processes import free_ports
from watched_run import WatchedRun
from orchestrator.outputs.figures import FIGURES
from orchestrator.outputs.recording import OBSTACLE_RGB, QUANTITIES, SECURITY_RGB, TAB10
from orchestrator.outputs.results import write_recording_file
from engine.runner import simulate
from protocol.scenario.loading import load_scenario


def test_recording_reads_back_with_rerun(tmp_path) -> None:
    from rerun.chunk import RrdReader
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=4"])
    path = tmp_path / "run.rrd"
    write_recording_file(path, s, simulate(s).arrays(), "test-recording")
    reader = RrdReader(str(path))
    (entry,) = reader.recordings()
    assert entry.recording_id == "test-recording"
    schema = reader.store().schema()
    paths = set(schema.entity_paths())
    expected = {"/world/map/robots", "/world/map/labels", "/world/map/robots/heading",
                "/world/map/control_points",
                "/world/map/virtual", "/world/map/formation", "/world/map/reference",
                "/world/map/reference_path", "/world/map/graph", "/world/map/paths",
                "/world/map/obstacles", "/world/map/obstacles/security",
                "/plots/tracking/x", "/plots/tracking/y"}
    expected |= {f"/plots/{q}/{rid}" for q in QUANTITIES for rid in s.robot_ids}
    assert expected <= paths, sorted(expected - paths)
    assert {"step", "sim_time"} <= {c.name for c in schema.index_columns()}
    assert len(reader.blueprints()) == 1
    rows = {c.entity_path: c.num_rows for c in reader.stream()
            if c.entity_path == "/plots/v/r1" and not c.is_static}
    assert sum(rows.values()) == s.steps


def test_report_writes_the_figures(tmp_path) -> None:
    out = tmp_path / "run"
    result = subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim",
                             str(CONFIGS / "paper-3-circle.yaml"), "--set", "duration=10",
                             "--out", str(out), "--no-figures", "--quiet"],
                            cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert (out / "recording.rrd").stat().st_size > 10_000
    assert not (out / "figures").exists()
    report = subprocess.run([sys.executable, "-m", "orchestrator.cli", "report", str(out)],
                            cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert report.returncode == 0, report.stderr
    for name in FIGURES:
        assert (out / "figures" / f"{name}.png").stat().st_size > 10_000


def _listening(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) listening on a port."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                if state == "0A" and int(local.split(":")[1], 16) == port:
                    found.append(local.split(":")[0])
    return found


def test_web_dashboard_renders_in_headless_chromium(tmp_path) -> None:
    """A paced lockstep run (--pace 1) held at step 120, so that the browser meets it in the
    middle however fast the machine steps: its plain address (no query) opens the run, whose
    robots and obstacle the screenshot shows; released, the run completes and its dashboard
    keeps serving; Ctrl-C then leaves with 0 and every server and process gone."""
    web_port, grpc_port = free_ports(2)
    out = tmp_path / "run"
    run = WatchedRun(subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", str(CONFIGS / "paper-3-line.yaml"),
         "--set", "duration=8", "--pace", "1", "--hold-at", "120", "--web",
         "--web-port", str(web_port), "--grpc-port", str(grpc_port), "--out", str(out),
         "--no-figures"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, start_new_session=True,
        env={k: v for k, v in os.environ.items() if k != "CI"}))   # Rerun is quiet on CI
    pids: list[int] = []
    viewer = web_port
    try:
        url = run.wait_for_line(r"^  dashboard: (\S+)", "the dashboard's address", 120).group(1)
        assert url == f"http://127.0.0.1:{web_port}/", url
        assert run.wait_held(120) == 120
        pids = list(json.loads((out / "pids.json").read_text()).values())
        viewer = _viewer_port(out)
        for port in (web_port, grpc_port, viewer):     # every server binds loopback only
            assert _listening(port) and set(_listening(port)) == {"0100007F"}, port
        with urllib.request.urlopen(url) as answer:         # the redirect, followed
            assert answer.url.startswith(f"http://127.0.0.1:{viewer}/?url="), answer.url
            assert urllib.parse.unquote(answer.url.split("?url=", 1)[1]) == \
                f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        shot = tmp_path / "viewer.png"
        result = check_viewer(url, {"robot": TAB10[0], "obstacle": OBSTACLE_RGB},
                              min_pixels=100, timeout=150, screenshot_path=str(shot))
        assert any("App started" in line for line in result.console), result.console[:20]
        assert not any("Rerun has crashed" in line for line in result.console)
        print("viewer check", result.seconds, result.pixels)
        assert result.pixels["robot"] >= 100 and result.pixels["obstacle"] >= 100, result.pixels
        assert run.proc.poll() is None, "the run ended while held"
        run.release()
        run.wait_for_line("dashboard still serving", "the finished run's dashboard", 120)
        run.proc.send_signal(signal.SIGINT)
        assert run.wait(30) == 0, run.stderr()
    finally:
        run.kill()
    log = (out / "logs" / "web-viewer.log").read_text()
    assert "Welcome to Rerun" not in log and "usage data" not in log, log[:500]
    deadline = time.monotonic() + 5
    while _listening(web_port) or _listening(grpc_port) or _listening(viewer):
        assert time.monotonic() < deadline, "the dashboard's servers are still listening"
        time.sleep(0.05)
    for pid in pids:
        assert not os.path.exists(f"/proc/{pid}") or \
            open(f"/proc/{pid}/stat").read().split()[2] == "Z"


def test_a_finished_runs_web_dashboard_opens_at_its_end_headless(tmp_path) -> None:
    """A lockstep `fleet run --web` of paper-3-line with its line slowed to 100 s (4800 steps,
    done in seconds), seen only after it is over with the headless command docs/dashboard.md
    gives: the first screenshot that draws the run shows the robots at the line's far end,
    above the obstacle, not at its start below it (oldest first, a browser drew such a run from
    t = 0 at about 2 s of run a second)."""
    web_port, grpc_port = free_ports(2)
    out = tmp_path / "run"
    run = WatchedRun(subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", str(CONFIGS / "paper-3-line.yaml"),
         "--set", "duration=120", "--set", "reference.period=100", "--web",
         "--web-port", str(web_port), "--grpc-port", str(grpc_port), "--out", str(out),
         "--no-figures", "--no-recording"], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True,
        env={k: v for k, v in os.environ.items() if k != "CI"}))
    try:
        said = run.wait_for_line(r"^  dashboard: (\S+)  \((.*)\)", "the dashboard's address", 120)
        assert said.group(2) == "the viewer follows the run's live end", said.group(0)
        run.wait_for_line(r"dashboard still serving at \S+  \(it opens at the run's end",
                          "the finished run's dashboard", 180)
        url = said.group(1)
        shot = tmp_path / "viewer.png"
        looked = _run_group([sys.executable, "tests/browser.py", url, "--out", str(shot)], 240)
        print(looked.stdout)
        assert looked.returncode == 0 and looked.stdout.startswith("drawn after"), \
            looked.stdout + looked.stderr
        png = shot.read_bytes()
        robot, obstacle = (_centroid(png, rgb) for rgb in (TAB10[0], OBSTACLE_RGB))
        assert robot[1] < obstacle[1] - 50, (robot, obstacle)      # screen y grows downwards
        run.proc.send_signal(signal.SIGINT)
        assert run.wait(30) == 0, run.stderr()
    finally:
        run.kill()
    assert DRAWN_COLOURS == {"robot": TAB10[0], "security circle": SECURITY_RGB}


def _run_group(command: list[str], timeout: float) -> subprocess.CompletedProcess:
    """`command` from the project's folder in a process group of its own, which is killed
    whatever happens (a browser leaves helpers behind if only its first process dies)."""
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(10)
    return subprocess.CompletedProcess(command, proc.returncode, stdout, stderr)


def _centroid(png: bytes, rgb: tuple[int, int, int]) -> tuple[float, float]:
    """Where a colour is in the formation view (the left 3/5 of a 1000x640 screenshot, below
    the top bar and above the time panel): x, y in pixels."""
    import io
    from PIL import Image
    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)[64:610, :600]
    ys, xs = np.nonzero(np.abs(image - np.array(rgb)).max(axis=-1) <= 30)
    assert len(xs) >= 20, (rgb, len(xs))
    return float(xs.mean()), float(ys.mean()) + 64


def _viewer_port(out: Path) -> int:
    """The port the rerun binary serves the viewer on, from its log."""
    log = out / "logs" / "web-viewer.log"
    wait_for(lambda: log.exists() and "Hosting a web-viewer at" in log.read_text(), 60,
             "the web viewer's start")
    return int(re.search(r"Hosting a web-viewer at http://[^:]+:(\d+)", log.read_text()).group(1))


@pytest.fixture(autouse=True, scope="module")
def _chromium_installed() -> None:
    assert os.path.exists("/usr/bin/chromium"), \
        "Debian's chromium is needed for the browser test (.ci/run installs it)"


def test_recording_shows_faults_and_lost_robots_as_events(tmp_path) -> None:
    """The fault timeline and the robots lost and back are text events at their steps."""
    from rerun.chunk import RrdReader
    s = load_scenario(CONFIGS / "paper-3-line.yaml", [
        "duration=4", "on_robot_loss.action=continue",
        "process_events=[{action: kill, robot: r2, at: 1}, {action: restart, robot: r2, at: 2.5}]",
        "faults=[{model: loss, probability: 0.2, kinds: [state], start: 0.5, stop: 3}]"])
    arrays = simulate(s).arrays()
    assert not arrays["live"][40:100, 1].any() and arrays["live"][100:, 1].all()
    path = tmp_path / "run.rrd"
    write_recording_file(path, s, arrays, "events")
    events = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != "/events":
            continue
        batch = chunk.to_record_batch()
        steps = batch.column("step").to_pylist()
        texts = next(batch.column(name).to_pylist() for name in batch.schema.names
                     if name.endswith(":text"))
        events += [(step, text[0] if isinstance(text, list) else text)
                   for step, text in zip(steps, texts)]
    assert sorted(events) == [
        (20, "fault starts: loss(probability=0.2) on state"),
        (40, "nemesis: kill r2"), (40, "r2 lost: the run goes on without it"),
        (100, "nemesis: restart r2"), (100, "r2 back in the run"),
        (120, "fault stops: loss(probability=0.2) on state")]


def test_the_layout_shows_the_whole_run_in_seconds_and_the_live_panel_only_live() -> None:
    """Time series over the whole run on the sim_time timeline (seconds, not steps); the
    command rate, which a finished run has no data for, only in a live dashboard."""
    from orchestrator.outputs.recording import blueprint
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    origins = {}
    for live in (True, False):
        b = blueprint(s, live=live)
        grid = b.root_container.contents[1]
        origins[live] = [str(v.origin) for v in grid.contents]
        assert "sim_time" in str(b.time_panel.timeline)
    assert "/plots/command_rate" in origins[True]
    assert "/plots/command_rate" not in origins[False]
    assert set(origins[True]) - set(origins[False]) == {"/plots/command_rate"}


def test_the_web_viewers_follow_the_newest_data_and_send_it_first(tmp_path) -> None:
    """The dashboard's and the replay's web viewers: the time panel's play state, read back
    from the blueprint sent, is "following" (Rerun's PlayState 3), and the gRPC server sends a
    late viewer the newest data first (the browser test above sees the end drawn first); a
    recording file keeps Rerun's default (no play state: it plays from the start)."""
    import inspect
    import rerun as rr
    from rerun.chunk import RrdReader
    from orchestrator.outputs import dashboard, viewer
    from orchestrator.outputs.recording import blueprint
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    states = {}
    for follow in (True, False):
        rec = rr.RecordingStream("formation-lab", recording_id=f"follow-{follow}")
        stream = rec.binary_stream()
        rec.send_blueprint(blueprint(s, live=follow, follow=follow), make_active=True,
                           make_default=True)
        rec.disconnect()
        path = tmp_path / f"follow-{follow}.rrd"
        path.write_bytes(stream.read(flush=False) or b"")
        reader = RrdReader(str(path))
        (store,) = reader.blueprints()
        states[follow] = [chunk.to_record_batch().column("TimePanelBlueprint:play_state")
                          .to_pylist() for chunk in reader.stream(store=store)
                          if chunk.entity_path == "/time_panel" and chunk.is_static and
                          "TimePanelBlueprint:play_state" in chunk.to_record_batch().schema.names]
    assert states == {True: [[[3]]], False: []}, states
    for source in (inspect.getsource(dashboard.run_dashboard), inspect.getsource(viewer.replay)):
        assert "web_sink(bind, grpc_port)" in source and "follow=True" in source
    assert "newest_first=True" in inspect.getsource(viewer.web_sink)


def test_a_thousand_robot_recording_opens_in_the_web_viewer(tmp_path) -> None:
    """`fleet sim` of 1000 robots for 2 s with the default recording (within its budget):
    the file, served by the rerun binary, opens in headless Chromium and draws the formation's
    graph and the series."""
    from orchestrator.outputs.viewer import rerun_binary, viewer_environment, viewer_url
    config = tmp_path / "grid.yaml"
    generated = subprocess.run([sys.executable, "-m", "orchestrator.cli", "generate", "grid",
                                "--robots", "1000", "--obstacles", "4", "--duration", "2"],
                               cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert generated.returncode == 0, generated.stderr
    config.write_text(generated.stdout)
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim", str(config),
                           "--out", str(out), "--no-figures", "--quiet"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    recording = out / "recording.rrd"
    assert recording.stat().st_size < 100e6
    grpc_port, web_port = free_ports(2)
    viewer = subprocess.Popen([rerun_binary(), "--serve-web", "--bind", "127.0.0.1", "--port",
                               str(grpc_port), "--web-viewer-port", str(web_port),
                               str(recording)], env=viewer_environment(),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    try:
        wait_for(lambda: _listening(web_port) and _listening(grpc_port), 60,
                 "the viewer's servers")
        url = viewer_url(web_port, f"rerun+http://127.0.0.1:{grpc_port}/proxy")
        # at this zoom an obstacle's centre is a pixel or two; its security circle is what
        # shows (the obstacles' red was also matched by the reddish robots of an old palette,
        # none of viridis' colours is near either)
        result = check_viewer(url, {"security circle": SECURITY_RGB}, min_pixels=5,
                              timeout=150, screenshot_path=str(tmp_path / "viewer.png"),
                              until=lambda png: _greenish(png) >= 3000)
        assert not any("Rerun has crashed" in line for line in result.console)
        assert result.pixels["security circle"] >= 5, result.pixels
        assert _greenish(result.screenshot) >= 3000, _greenish(result.screenshot)
        print("viewer check", result.seconds)
    finally:
        os.killpg(viewer.pid, signal.SIGKILL)
        viewer.wait(10)


def _greenish(png: bytes) -> int:
    """Pixels of the formation view (at 1000x640) where green clearly leads: the graph's thin
    lines, blended by antialiasing (a colour match misses most of them)."""
    import io
    from PIL import Image
    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    view = image[80:600, 10:590]
    return int((view[..., 1] - np.maximum(view[..., 0], view[..., 2]) > 25).sum())
