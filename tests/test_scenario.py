"""Scenario parsing, validation and serialisation."""

from __future__ import annotations

import copy
import math
import subprocess
import sys

import pytest

from conftest import CONFIGS, PAPER_CASES, ROOT, raw_config
from protocol.scenario.loading import apply_override, load_scenario, read_yaml
from protocol.scenario.errors import ScenarioError
from protocol.scenario.parse import parse_scenario
from protocol.scenario.serialise import scenario_to_dict
from protocol.scenario.spec import CircleObstacle, PolygonObstacle


@pytest.mark.parametrize("name", PAPER_CASES)
def test_paper_configs_load_and_round_trip(name: str) -> None:
    s = load_scenario(CONFIGS / f"{name}.yaml")
    assert s.name == name
    again = parse_scenario(scenario_to_dict(s))
    assert again == s


def test_paper_4_agent_numbers() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    assert [r.pose[0] for r in s.robots] == [0, -2, -3, -1]
    assert [r.pose[1] for r in s.robots] == [0, 1.8, -1, -0.8]
    assert [r.pose[2] for r in s.robots] == [0, -0.6, 1.14, 0]
    for r, angle in zip(s.robots, (3 * math.pi / 2, 2 * math.pi, math.pi / 2, math.pi)):
        assert r.z == pytest.approx((1.5 * math.cos(angle), 1.5 * math.sin(angle)), abs=1e-12)
    assert (s.gains.gamma, s.gains.lam, s.gains.k) == (1.0, 0.8, 0.1)
    assert (s.dt, s.control_point_distance, s.transition_time) == (0.025, 0.1, 0.8)


def test_polygons_are_stored_counter_clockwise() -> None:
    raw = raw_config("paper-4-agents")
    raw["obstacles"] = [{"kind": "polygon", "vertices": [[5, 5], [5, 6], [6, 6], [6, 5]],
                         "sigma": 0.2}]
    s = parse_scenario(raw)
    (poly,) = s.obstacles
    assert isinstance(poly, PolygonObstacle)
    v = poly.vertices
    area2 = sum(v[i][0] * v[(i + 1) % 4][1] - v[(i + 1) % 4][0] * v[i][1] for i in range(4))
    assert area2 > 0


def _mutate(raw: dict, path: str, value) -> dict:
    raw = copy.deepcopy(raw)
    apply_override(raw, f"{path}={value}", "test")
    return raw


BAD = [
    # (mutation as --set, expected key path, expected words)
    ("gains.kappa=1", "gains.kappa", "unknown key"),
    ("dt=fast", "dt", "expected a number"),
    ("dt=.nan", "dt", "finite"),
    ("duration=.inf", "duration", "finite"),
    ("robots.1.id=r1", "robots[1].id", "duplicate robot id"),
    ("robots.1.id=R2", "robots[1].id", "must match"),
    ("robots.1.id=a/b", "robots[1].id", "must match"),
    ("robots.1.id=" + "x" * 33, "robots[1].id", "must match"),
    ("graph.edges.0=[r1, r9]", "graph.edges[0]", "unknown robot 'r9'"),
    ("graph.edges.0=[r2, r2]", "graph.edges[0]", "self-loop"),
    ("graph.edges.0=[r1, r2, 0]", "graph.edges[0].weight", "must be > 0"),
    ("graph.edges.0=[r1, r2, -1]", "graph.edges[0].weight", "must be > 0"),
    ("graph.edges=[[r1, r2], [r3, r4]]", "graph.edges", "components: {r1, r2}; {r3, r4}"),
    ("leader=r7", "leader", "not one of the robots"),
    ("control_point_distance=0", "control_point_distance", "must be > 0"),
    ("dt=-0.01", "dt", "must be > 0"),
    ("gains.gamma=0", "gains.gamma", "must be > 0"),
    ("gains.lambda=-1", "gains.lambda", "must be > 0"),
    ("gains.k=0", "gains.k", "must be > 0"),
    ("robots.0.pose=[0, 0]", "robots[0].pose", "list of 3 numbers"),
    ("robots.0.pose=[0, 0, true]", "robots[0].pose[2]", "expected a number"),
    ("controller.transition=smooth", "controller.transition", "must be one of"),
    ("obstacles.0={kind: polygon, vertices: [[5, 5], [6, 5], [7, 5]], sigma: 0.2}",
     "obstacles[0].vertices", "degenerate"),
    ("obstacles.0={kind: polygon, vertices: [[5, 5], [5, 5], [6, 6], [5, 6]], sigma: 0.2}",
     "obstacles[0].vertices", "degenerate"),
    ("obstacles.0={kind: polygon, vertices: [[5, 5], [8, 5], [6, 6], [8, 8], [5, 8]], sigma: 0.2}",
     "obstacles[0].vertices", "not convex"),
    ("obstacles.0={kind: polygon, vertices: [[6, 5], [7.176, 8.618], [4.098, 6.382], "
     "[7.902, 6.382], [4.824, 8.618]], sigma: 0.2}", "obstacles[0].vertices", "not convex"),
    ("obstacles.0={kind: circle, center: [0.2, 0.1], sigma: 0.5}", "robots[0].pose",
     "starts inside the security distance of obstacles[0]"),
    ("sensing.mode=range_finder", "obstacles[0].radius", "cannot hit a point"),
]


@pytest.mark.parametrize("assignment, key_path, words", BAD, ids=[b[0][:40] for b in BAD])
def test_bad_config_is_named(raw4: dict, assignment: str, key_path: str, words: str) -> None:
    path, _, value = assignment.partition("=")
    bad = _mutate(raw4, path, value)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(bad, "cases.yaml")
    assert info.value.key_path == key_path
    assert words in str(info.value)
    assert str(info.value).startswith(f"cases.yaml: {key_path}: ")


def test_missing_leader_key(raw4: dict) -> None:
    del raw4["leader"]
    with pytest.raises(ScenarioError, match=r"^x.yaml: leader: missing required key"):
        parse_scenario(raw4, "x.yaml")


def test_override_by_robot_id_and_index(raw4: dict) -> None:
    apply_override(raw4, "robots.r2.pose=[1, 2, 3]", "t")
    apply_override(raw4, "robots.0.z=[0, 0]", "t")
    apply_override(raw4, "controller.neighbour_velocity=exact", "t")
    s = parse_scenario(raw4)
    assert s.robots[1].pose == (1.0, 2.0, 3.0)
    assert s.robots[0].z == (0.0, 0.0)
    assert s.controller.neighbour_velocity == "exact"


def test_exponent_numbers_are_numbers_in_files_and_overrides(tmp_path) -> None:
    """PyYAML alone reads `1e-6` as a string (YAML 1.1 wants `1.0e-6`); a scenario means the
    number, in a file and in --set; a quoted one stays a string and is refused."""
    assert read_yaml("[1e-6, 2E+3, -3.5e2, 1_0e1, 1e, e5, '1e-6']") == [
        1e-6, 2000.0, -350.0, 100.0, "1e", "e5", "1e-6"]
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["controller.exact_tolerance=1e-6"])
    assert s.controller.exact_tolerance == 1e-6
    text = (CONFIGS / "paper-4-agents.yaml").read_text()
    assert "\ndt: 0.025 " in text
    (tmp_path / "e.yaml").write_text(text.replace("\ndt: 0.025 ", "\ndt: 5e-2 "))
    assert load_scenario(tmp_path / "e.yaml").dt == 0.05
    with pytest.raises(ScenarioError, match="exact_tolerance: expected a number, got str"):
        load_scenario(CONFIGS / "paper-4-agents.yaml", ["controller.exact_tolerance='1e-6'"])


def test_override_without_equals_is_an_error(raw4: dict) -> None:
    with pytest.raises(ScenarioError, match="expected key.path=value"):
        apply_override(raw4, "dt", "t")


def test_yaml_syntax_error_names_the_line(tmp_path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nrobots: [\n")
    with pytest.raises(ScenarioError, match=r"bad.yaml: not valid YAML at line \d+"):
        load_scenario(bad)


def _fleet(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


def test_cli_reports_config_error_with_exit_code_2(tmp_path) -> None:
    result = _fleet("check", str(CONFIGS / "paper-4-agents.yaml"), "--set", "gains.k=-1")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().endswith("paper-4-agents.yaml: gains.k: must be > 0, got -1 "
                                          "(from --set 'gains.k=-1')")
    missing = _fleet("sim", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "o"))
    assert missing.returncode == 2 and "cannot read the file" in missing.stderr
    assert "Traceback" not in missing.stderr


def test_cli_check_ok() -> None:
    result = _fleet("check", str(CONFIGS / "paper-10-agents.yaml"))
    assert result.returncode == 0, result.stderr
    assert "ok: paper-10-agents: 10 robots" in result.stdout


def test_circle_obstacle_default_radius_is_a_point(raw4: dict) -> None:
    (column,) = parse_scenario(raw4).obstacles
    assert isinstance(column, CircleObstacle) and column.radius == 0.0


@pytest.mark.parametrize("fault, key_path, words", [
    ("{model: lag}", "faults[0]", "unknown fault 'lag'"),
    ("{model: loss, probability: 2}", "faults[0]", "probability must be in [0, 1]"),
    ("{model: loss, p: 0.1}", "faults[0]", "unknown parameter 'p'"),
    ("{model: loss, kinds: [radio]}", "faults[0].kinds[0]", "not one of"),
    ("{model: sensor, kinds: [state]}", "faults[0].kinds[0]", "only on 'sense' links"),
    ("{model: sensor, noise_std_m: -1}", "faults[0]", "noise_std_m must be >= 0"),
    ("{model: loss, senders: [r9]}", "faults[0].senders[0]", "neither a robot nor the world"),
    ("{model: loss, start: 5, stop: 2}", "faults[0].stop", "must be after start"),
])
def test_bad_faults_are_named(raw4: dict, fault: str, key_path: str, words: str) -> None:
    apply_override(raw4, f"faults=[{fault}]", "t")
    with pytest.raises(ScenarioError) as info:
        parse_scenario(raw4, "f.yaml")
    assert info.value.key_path == key_path and words in str(info.value)


def test_faults_need_delayed_velocities_and_round_trip(raw4: dict) -> None:
    apply_override(raw4, "faults=[{model: latency, latency_ms: 50, kinds: [cmd], stop: 9}]", "t")
    s = parse_scenario(raw4)
    assert parse_scenario(scenario_to_dict(s)) == s
    assert s.faults[0].params == (("latency_ms", 50),) and s.faults[0].stop == 9.0
    apply_override(raw4, "controller.neighbour_velocity=exact", "t")
    with pytest.raises(ScenarioError, match="faults: network faults need"):
        parse_scenario(raw4)


@pytest.mark.parametrize("events, key_path, words", [
    ("[{action: restart, robot: r2, at: 3}]", "process_events[0].action",
     "'r2' is running at 3 s; its next event can only be kill or freeze"),
    ("[{action: freeze, robot: r2, at: 3}, {action: restart, robot: r2, at: 5}]",
     "process_events[1].action", "can only be thaw"),
    ("[{action: kill, robot: r2, at: 3}, {action: restart, robot: r2, at: 2}]",
     "process_events[1].at", "must be in time order"),
    ("[{action: freeze, robot: r2, at: 3}]", "process_events", "never thawed"),
    ("[{action: pause, robot: r2, at: 3}]", "process_events[0].action", "one of"),
])
def test_bad_process_events_are_named(raw4: dict, events: str, key_path: str,
                                      words: str) -> None:
    apply_override(raw4, f"process_events={events}", "t")
    apply_override(raw4, "on_robot_loss.action=continue", "t")
    with pytest.raises(ScenarioError) as info:
        parse_scenario(raw4, "f.yaml")
    assert info.value.key_path == key_path and words in str(info.value), str(info.value)


def test_process_events_may_repeat_and_go_with_faults(raw4: dict) -> None:
    apply_override(raw4, "process_events=[{action: freeze, robot: r2, at: 1}, "
                   "{action: thaw, robot: r2, at: 2}, {action: kill, robot: r2, at: 3}, "
                   "{action: restart, robot: r2, at: 4}, {action: freeze, robot: r2, at: 5}, "
                   "{action: thaw, robot: r2, at: 6}]", "t")
    apply_override(raw4, "on_robot_loss.action=continue", "t")
    apply_override(raw4, "faults=[{model: loss, probability: 0.1}]", "t")
    s = parse_scenario(raw4)
    assert [e.action for e in s.process_events] == ["freeze", "thaw", "kill", "restart",
                                                     "freeze", "thaw"]
    assert parse_scenario(scenario_to_dict(s)) == s


def test_a_remembered_scenario_is_returned_only_while_its_file_is_unchanged(tmp_path) -> None:
    """The robot launcher parses the scenario once for all the robots it forks."""
    from protocol.scenario.loading import remember_scenario
    path = tmp_path / "s.yaml"
    path.write_bytes((CONFIGS / "paper-4-agents.yaml").read_bytes())
    remember_scenario(path)
    first = load_scenario(path)
    assert load_scenario(path) is first
    assert load_scenario(path, ["duration=5"]) is not first        # overrides: parsed anew
    assert load_scenario(path, ["duration=5"]).duration == 5
    path.write_bytes(path.read_bytes().replace(b"duration: 200", b"duration: 7"))
    changed = load_scenario(path)
    assert changed is not first and changed.duration == 7
