"""`fleet sim` end to end: the run folder's files, shapes and metric keys; package layering."""

from __future__ import annotations

import ast
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, ROOT
from protocol.scenario.loading import load_scenario
from engine.metrics import compute_metrics
from protocol.scenario.parse import parse_scenario


def test_fleet_sim_writes_the_run_folder(tmp_path) -> None:
    out = tmp_path / "run"
    result = subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim",
                             str(CONFIGS / "paper-3-line.yaml"), "--out", str(out),
                             "--set", "duration=5"], cwd=ROOT, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert "final virtual centre" in result.stdout
    with np.load(out / "trajectory.npz") as data:
        t, n = 200, 3
        shapes = {"t": (t,), "robots": (n,), "pose": (t, n, 3), "alpha": (t, n, 2),
                  "alpha_v": (t, n, 2), "cmd": (t, n, 2), "h": (t, n), "clearance": (t, n),
                  "reference": (t, 2), "alpha_dot": (t, n, 2)}
        for key, shape in shapes.items():
            assert data[key].shape == shape, key
        assert list(data["robots"]) == ["r1", "r2", "r3"]
        assert np.all(np.isfinite(data["pose"]))
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ["final_virtual_centre", "final_formation_spread", "leader_tracking_error_final",
                "min_clearance", "collisions", "max_dv", "max_dw", "velocity_jumps",
                "avoidance_activated", "steps", "wall_s", "max_omega_dt"]:
        assert key in metrics
    assert metrics["steps"] == 200
    saved = parse_scenario(yaml.safe_load((out / "scenario.yaml").read_text()))
    assert saved.duration == 5.0


def test_metrics_against_a_hand_built_trajectory() -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["metrics.startup_window=0.05"])
    t = np.arange(4) * s.dt
    pose = np.zeros((4, 3, 3))
    pose[:, 1, 0] = [5, 5, 0.1, 5]                  # robot 2 bumps into the leader at k = 2
    pose[:, 2, 0] = -5
    alpha = pose[..., :2].copy()
    alpha_v = np.zeros((4, 3, 2))
    alpha_v[-1] = [[0, 0], [0.3, 0.4], [-0.3, -0.4]]
    cmd = np.zeros((4, 3, 2))
    cmd[:, 0, 0] = [0.0, 0.0, 0.2, 0.21]            # dv 0.2 at k = 2 (t_1 = 0.025 < 0.05: skipped)
    cmd[:, 1, 1] = [0.0, 0.0, 0.0, -0.7]            # |domega| 0.7 at k = 3: counted
    arrays = {"t": t, "pose": pose, "alpha": alpha, "alpha_v": alpha_v, "cmd": cmd,
              "h": np.array([[0, 0, 0], [0, 0.1, 0], [0, 0, 0], [0, 0, 0]], float),
              "clearance": np.full((4, 3), 0.5), "reference": np.zeros((4, 2)),
              "exact_rounds": np.ones(4, int)}
    m = compute_metrics(s, arrays, 1.0)
    assert m["final_virtual_centre"] == [0.0, 0.0]
    assert m["final_formation_spread"] == pytest.approx(0.5)
    assert m["collisions"] == 1
    assert m["max_dv"] == pytest.approx(0.01) and m["max_dw"] == pytest.approx(0.7)
    assert m["velocity_jumps"] == 1
    assert m["avoidance_activated"] == ["r2"]
    assert m["max_omega_dt"] == pytest.approx(0.7 * s.dt)


PROJECT = ("faults", "protocol", "model", "ros2", "agent", "world", "engine", "orchestrator",
           "bench")
"""The project's top-level code folders."""


def _imports(package: str) -> set[str]:
    """Every module the package's files import, at any depth and anywhere in a file (an import
    inside a function counts: a late import does not make an arrow go away)."""
    found = set()
    module = ROOT / (package.replace(".", "/") + ".py")       # a module, or a package's files
    paths = [module] if module.exists() else list((ROOT / package.replace(".", "/")).rglob("*.py"))
    assert paths, package
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                found.add(node.module)
                found.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
    return found


def _reaches(imports: set[str], targets: set[str]) -> set[str]:
    return {m for m in imports for t in targets if m == t or m.startswith(t + ".")}


# The floors, lowest first: the fault models (faults/) import nothing of the project; the
# scenario schema builds on them (it checks a fault's parameters with its model) and the wire
# format on nothing; the Zenoh session and the process shell on those; the model (model/:
# physics, sensing, the law) on the scenario, its law in plain Python; ROS 2 (ros2/: the
# world's ROS 2 backend, the live view, `fleet ros2-sim`) on the model, never on the world that
# uses it; the robot (agent/) and the world (world/) never on each other; the in-process engine
# (engine/) on both; the orchestrator on everything; bench/ on anything.
LAYERS = [
    ("faults", {"protocol", "model", "ros2", "agent", "world", "engine", "orchestrator",
                "bench"}),
    ("protocol", {"model", "ros2", "agent", "world", "engine", "orchestrator", "bench"}),
    ("model", {"ros2", "agent", "world", "engine", "orchestrator", "bench"}),
    ("ros2", {"world", "agent", "engine", "orchestrator", "bench"}),
    ("protocol.scenario", {"protocol.wire", "protocol.session", "protocol.shell"}),
    ("protocol.wire", {"protocol.scenario", "protocol.session", "protocol.shell", "faults"}),
    ("protocol.session", {"protocol.shell"}),
    ("agent", {"ros2", "world", "engine", "orchestrator", "bench", "numba"}),
    ("world", {"agent", "engine", "orchestrator", "bench"}),
    ("protocol.rules", {"model", "ros2", "agent", "world", "engine", "orchestrator", "bench",
                        "numba"}),
    ("model.law", {"numba", "numpy", "model.compiled"}),
    ("model.laws", {"numba", "numpy", "model.compiled"}),
    ("engine", {"orchestrator", "bench"}),
    ("orchestrator", {"bench"}),
]


@pytest.mark.parametrize("package, forbidden", LAYERS)
def test_dependencies_point_one_way(package: str, forbidden: set[str]) -> None:
    assert not _reaches(_imports(package), forbidden)


def test_the_layering_covers_every_package() -> None:
    packages = {path.parent.name for path in ROOT.glob("*/__init__.py")}
    assert packages == set(PROJECT) - {"bench"}      # bench/ holds scripts, not a package
    assert packages <= {package for package, _ in LAYERS}


@pytest.mark.parametrize("command", [[], ["check"], ["sim"], ["ros2-sim"], ["rviz"]])
def test_help_on_every_subcommand(command) -> None:
    result = subprocess.run([sys.executable, "-m", "orchestrator.cli", *command, "--help"],
                            cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and "usage: fleet" in result.stdout


def _fleet_in(cwd, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    import os
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_a_run_with_set_gets_a_folder_of_its_own(tmp_path) -> None:
    """Following a hint to try `--set ...` leaves the plain run's folder as it was."""
    line = str(CONFIGS / "paper-3-line.yaml")
    plain = _fleet_in(tmp_path, "sim", line, "--quiet", "--no-recording", "--no-figures")
    assert plain.returncode == 0, plain.stderr
    before = (tmp_path / "runs" / "paper-3-line" / "trajectory.npz").read_bytes()
    tried = _fleet_in(tmp_path, "sim", line, "--set", "controller.transition=literal",
                      "--no-recording", "--no-figures")
    assert tried.returncode == 0, tried.stderr
    assert "->  runs/paper-3-line--controller.transition=literal" in tried.stdout
    assert (tmp_path / "runs" / "paper-3-line" / "trajectory.npz").read_bytes() == before
    odd = _fleet_in(tmp_path, "check", line, "--set", "robots.r2.pose=[0, 1, 0]")
    assert odd.returncode == 0
    from orchestrator.cli import default_run_folder
    folder = default_run_folder("x", ["robots.r2.pose=[0, 1, 0]", "dt=0.05"])
    assert folder.parent.name == "runs" and "/" not in folder.name and " " not in folder.name
    assert folder != default_run_folder("x", ["robots.r2.pose=[0,_1,_0]", "dt=0.05"])


def test_clearance_says_what_it_is_and_the_version_is_printed(tmp_path) -> None:
    done = _fleet_in(tmp_path, "sim", str(CONFIGS / "paper-10-agents.yaml"), "--out",
                     str(tmp_path / "run"), "--no-recording", "--no-figures")
    assert done.returncode == 0, done.stderr
    row = next(line for line in done.stdout.splitlines() if "min clearance" in line)
    assert "min clearance (distance - sigma)" in row and "inside a security circle" in row
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["min_clearance"] < 0 and "minus its security distance sigma" in \
        metrics["min_clearance_is"]
    version = _fleet_in(tmp_path, "--version")
    assert version.returncode == 0 and version.stdout.startswith("fleet 0.1.0")


def test_leaving_a_finished_runs_dashboard_exits_0(tmp_path) -> None:
    """`fleet run --web`, then Ctrl-C once the run is done and its dashboard still serves (the
    documented way to stop serving): exit 0, as status.json says completed."""
    import os
    import signal
    from orchestrator.run.processes import free_ports
    from watched_run import WatchedRun
    web_port, grpc_port = free_ports(2)
    out = tmp_path / "run"
    run = WatchedRun(subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", str(CONFIGS / "paper-3-line.yaml"),
         "--set", "duration=1", "--web", "--web-port", str(web_port), "--grpc-port",
         str(grpc_port), "--out", str(out), "--no-figures"], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True),
        stream=None)
    try:
        run.wait_for_line("dashboard still serving", "the finished run's dashboard", 120)
        run.proc.send_signal(signal.SIGINT)
        code = run.wait(30)
    finally:
        if run.proc.poll() is None:
            os.killpg(run.proc.pid, signal.SIGKILL)
    assert code == 0, run.stderr()
    assert json.loads((out / "status.json").read_text())["status"] == "completed"
