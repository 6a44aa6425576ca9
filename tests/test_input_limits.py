"""Hostile or careless scenario input: encodings, run names, sizes, memory, starts that overlap,
obstacles that overlap, and the fast paths that keep checking a large fleet linear."""

from __future__ import annotations

import codecs
import copy
import dataclasses
import math
import os
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import CONFIGS, PAPER_CASES, ROOT, raw_config
from orchestrator.experiments.experiment import expand, load_experiment
from protocol.scenario.connectivity import graph_components
from protocol.scenario.errors import ScenarioError
from protocol.scenario.geometry import obstacle_distance
from protocol.scenario.limits import MAX_ROBOTS, MAX_STEPS
from protocol.scenario.parse import parse_scenario
from protocol.scenario.serialise import scenario_to_dict
from protocol.scenario.spec import CircleObstacle, Edge, PolygonObstacle
from protocol.scenario.preflight import (RunMemory, available_memory, first_close_pair,
                                      first_start_in_obstacle, memory_problem, run_memory,
                                      scenario_warnings, surface_distance)
from protocol.scenario.loading import load_scenario

EXPERIMENTS = sorted((CONFIGS / "experiments").glob("*.yaml"))


def _fleet(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def _error(raw: dict) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(raw)
    return info.value


# ---------------------------------------------------------------------------------------------
# Encodings


def test_binary_file_is_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "blob.yaml"
    path.write_bytes(b"\x7fELF\x02\x01\x01\x00\x00\x00\xff\xfe\x00")
    with pytest.raises(ScenarioError, match=r"blob.yaml: not UTF-8 text: byte 0xff at offset "
                       r"10 \(line 1\) \(it looks like a binary file\)"):
        load_scenario(path)


def test_latin1_file_names_the_byte_and_its_offset(tmp_path: Path) -> None:
    path = tmp_path / "latin1.yaml"
    text = (CONFIGS / "paper-4-agents.yaml").read_text().replace("name: paper-4-agents",
                                                                 "name: caf\u00e9")
    path.write_bytes(text.encode("latin-1"))
    offset = text.index("\u00e9")
    line = text.count("\n", 0, offset) + 1
    with pytest.raises(ScenarioError, match=rf"not UTF-8 text: byte 0xe9 at offset {offset} "
                       rf"\(line {line}\)$"):
        load_scenario(path)


def test_utf16_file_is_named_as_such(tmp_path: Path) -> None:
    path = tmp_path / "utf16.yaml"
    path.write_bytes((CONFIGS / "paper-4-agents.yaml").read_text().encode("utf-16"))
    assert path.read_bytes().startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE))
    with pytest.raises(ScenarioError, match=r"not UTF-8 text: byte 0x(ff|fe) at offset 0 .*"
                       r"UTF-16 byte-order mark; save it as UTF-8"):
        load_scenario(path)


def test_utf8_with_a_byte_order_mark_reads_like_without(tmp_path: Path) -> None:
    path = tmp_path / "bom.yaml"
    path.write_bytes(codecs.BOM_UTF8 + (CONFIGS / "paper-4-agents.yaml").read_bytes())
    assert load_scenario(path) == load_scenario(CONFIGS / "paper-4-agents.yaml")


def test_utf8_after_a_byte_order_mark_counts_offsets_in_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bom.yaml"
    path.write_bytes(codecs.BOM_UTF8 + b"name: x\n\xc3")
    with pytest.raises(ScenarioError, match=r"byte 0xc3 at offset 11 \(line 2\)"):
        load_scenario(path)


def test_yaml_refusing_a_control_character_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "nul.yaml"
    path.write_bytes(b"schema: 1\nname: a\x00b\n")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: not valid YAML at line 2, column 8: character "
                                      "#x0000 is not allowed")
    assert "\n" not in str(info.value)


def test_yaml_nested_too_deeply_is_a_scenario_error(tmp_path: Path) -> None:
    path = tmp_path / "deep.yaml"
    path.write_text("robots: " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(path)


@pytest.mark.parametrize("content", [b"\xff\xfe\x00\x01", "name: \u00e9".encode("latin-1"),
                                     "name: x".encode("utf-16")])
def test_cli_bad_encoding_exits_2_without_a_traceback(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    result = _fleet("check", str(path))
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    assert f"fleet check: error: {path}: not UTF-8 text: byte 0x" in result.stderr


# ---------------------------------------------------------------------------------------------
# Names


@pytest.mark.parametrize("name", ["../../x", "..", ".", "a/b", "/tmp/x", "/", ".hidden", "",
                                  "a\\b", "run name", "x" * 65, "caf\u00e9", "-rf"])
def test_a_name_that_is_not_one_plain_path_component_is_refused(raw4: dict, name: str) -> None:
    raw4["name"] = name
    err = _error(raw4)
    assert err.key_path == "name"
    assert "runs/<name>" in err.reason


@pytest.mark.parametrize("name", ["a", "paper-4-agents", "loss_sweep", "Sweep.v2", "x" * 64,
                                  "0"])
def test_plain_names_are_accepted(raw4: dict, name: str) -> None:
    raw4["name"] = name
    assert parse_scenario(raw4).name == name


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.stem)
def test_every_shipped_experiment_still_loads(path: Path) -> None:
    exp = load_experiment(path)              # parses every run of it
    assert all(parse_scenario(spec.scenario).name == exp.name for spec in expand(exp))


def test_cli_sim_refuses_a_name_outside_runs(tmp_path: Path) -> None:
    result = _fleet("sim", str(CONFIGS / "paper-3-line.yaml"), "--set", "name=../../escaped",
                    cwd=tmp_path)
    assert result.returncode == 2
    assert "paper-3-line.yaml: name: '../../escaped' must be" in result.stderr
    assert not (tmp_path.parent.parent / "escaped").exists()
    assert not (tmp_path / "runs").exists()


# ---------------------------------------------------------------------------------------------
# Sizes


def test_a_huge_duration_is_refused_before_anything_is_built(raw4: dict) -> None:
    raw4["duration"] = 1_000_000_000_000
    err = _error(raw4)
    assert err.key_path == "duration"
    assert "4e+13 steps; at most 1e+07 steps" in err.reason


def test_the_step_limit_is_inclusive(raw4: dict) -> None:
    raw4["dt"], raw4["duration"] = 0.5, 0.5 * MAX_STEPS
    assert parse_scenario(raw4).steps == MAX_STEPS
    raw4["duration"] = 0.5 * (MAX_STEPS + 1)
    assert _error(raw4).key_path == "duration"


def test_too_many_robots_are_refused_by_count(raw4: dict) -> None:
    raw4["robots"] = raw4["robots"][:1] * (MAX_ROBOTS + 1)      # not even parsed one by one
    err = _error(raw4)
    assert (err.key_path, err.reason) == ("robots", f"{MAX_ROBOTS + 1} robots; at most "
                                          f"{MAX_ROBOTS} (the limit of this program)")


@pytest.mark.parametrize("key, value, path, words", [
    ("sensing", {"mode": "ideal", "beams": 10**9}, "sensing.beams", "must be <= 10000"),
    ("controller", {"exact_max_rounds": 10**7}, "controller.exact_max_rounds",
     "must be <= 10000"),
    ("obstacles", [{"kind": "circle", "center": [50, 50], "sigma": 0.1}] * 1001, "obstacles",
     "1001 obstacles; at most 1000"),
    ("obstacles", [{"kind": "polygon", "sigma": 0.1,
                    "vertices": [[50 + math.cos(a), 50 + math.sin(a)]
                                 for a in (2 * math.pi * k / 1001 for k in range(1001))]}],
     "obstacles[0].vertices", "1001 vertices; at most 1000"),
    ("faults", [{"model": "loss", "probability": 0.1}] * 1001, "faults",
     "1001 faults; at most 1000"),
    ("process_events", [{"action": "kill", "robot": "r2", "at": 1.0}] * 10_001,
     "process_events", "10001 process events; at most 10000"),
])
def test_counts_have_hard_limits(raw4: dict, key: str, value, path: str, words: str) -> None:
    raw4[key] = value
    err = _error(raw4)
    assert err.key_path == path
    assert words in err.reason


def test_cli_sim_of_a_huge_duration_exits_2(tmp_path: Path) -> None:
    result = _fleet("sim", str(CONFIGS / "paper-3-line.yaml"), "--set", "duration=1000000000000",
                    "--out", str(tmp_path / "run"))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert "paper-3-line.yaml: duration: 1e+12 s in steps of dt = 0.025 s" in result.stderr
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------------------------------------
# Memory


def test_trajectory_estimate_is_the_size_of_the_recorded_arrays() -> None:
    import numpy as np

    from engine.runner import simulate

    raw = raw_config("paper-3-line")
    raw["duration"] = 0.5
    s = parse_scenario(raw)
    arrays = simulate(s).arrays()
    stored = sum(a.nbytes for k, a in arrays.items() if k != "robots")
    assert run_memory(s).trajectory == stored
    assert isinstance(arrays["pose"], np.ndarray)


def test_memory_estimate_grows_with_robots_times_steps() -> None:
    from protocol.scenario.preflight import PROCESS_BYTES
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")     # 4 robots, 8000 steps, 1 column
    m = run_memory(s)
    assert m.trajectory == 8000 * 4 * 121 + 8000 * 32
    assert m.peak == PROCESS_BYTES + m.trajectory + 8000 * 4 * (3 * 16 + 3)
    assert m.outputs == 0
    more = run_memory(dataclasses.replace(s, robots=s.robots * 3))   # sizes only are read
    # 3 times the robots: 3 times the metrics' memory, not 9
    assert more.peak - more.trajectory == 3 * (m.peak - m.trajectory) - 2 * PROCESS_BYTES
    thin = run_memory(s, record_every=10)       # fleet sim --record-every 10, no faults
    assert thin.trajectory == 800 * 4 * 121 + 800 * 32
    # a tenth of the rows, held twice (the kept rows and their copy as they are written)
    assert thin.peak - PROCESS_BYTES < (m.peak - PROCESS_BYTES) / 4
    longer = run_memory(parse_scenario({**scenario_to_dict(s), "duration": 400.0}))
    assert longer.peak - PROCESS_BYTES == 2 * (m.peak - PROCESS_BYTES)
    # the outputs: the recording by its points, the figures in this process or a child's
    recorded = run_memory(s, recording_points=1_000_000)
    drawn = run_memory(s, recording_points=1_000_000, figures=True)
    child = run_memory(s, recording_points=1_000_000, figures=True, figure_child=True)
    assert m.peak < recorded.peak == child.peak < drawn.peak
    assert drawn.outputs == drawn.peak - m.peak


def test_memory_problem_says_the_estimate_the_budget_and_the_ways_out() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    m = RunMemory(trajectory=12_000_000, peak=3_400_000_000)
    assert memory_problem(s, m, 3_400_000_000) is None
    assert memory_problem(s, m, None) is None           # unknown: not refused
    message = memory_problem(s, m, 2_000_000_000)
    assert message is not None
    for words in ("about 3.4 GB", "trajectory 12 MB", "4 robots x 8000 steps",
                  "2 GB is available on this machine", "shorter duration", "larger dt",
                  "fewer robots", "--max-memory GB"):
        assert words in message
    given = memory_problem(s, m, 1_000_000_000, budget_given=True)
    assert given is not None and "1 GB is --max-memory" in given


def test_available_memory_reads_meminfo_and_the_cgroup_limit(tmp_path: Path) -> None:
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:       24000000 kB\nMemAvailable:    2000000 kB\n")
    cgroup = tmp_path / "cgroup"
    cgroup.mkdir()
    assert available_memory(meminfo, cgroup) == 2_000_000 * 1024
    (cgroup / "memory.max").write_text("max\n")
    (cgroup / "memory.current").write_text("1\n")
    assert available_memory(meminfo, cgroup) == 2_000_000 * 1024
    (cgroup / "memory.max").write_text("1500000000\n")
    (cgroup / "memory.current").write_text("500000000\n")
    assert available_memory(meminfo, cgroup) == 1_000_000_000


def test_cli_refuses_a_run_that_does_not_fit_and_check_reports_the_estimate(
        tmp_path: Path) -> None:
    config = str(CONFIGS / "paper-3-line.yaml")
    check = _fleet("check", config)
    assert check.returncode == 0
    assert "trajectory ~711 kB (a run needs ~348 MB with the default recording and figures)" \
        in check.stdout
    # fleet sim draws its figures in a child: the larger process is this one, with the
    # recording; fleet run draws them after the recording, in the same process
    for command, needs, extra in (("sim", "348 MB", ()), ("run", "418 MB", ()),
                                  ("sim", "201 MB", ("--no-recording", "--no-figures"))):
        result = _fleet(command, config, "--max-memory", "0.001", "--out",
                        str(tmp_path / command), *extra)
        assert result.returncode == 2, result.stderr
        assert (f"paper-3-line.yaml: a run needs about {needs} of memory (trajectory 711 kB"
                in result.stderr), result.stderr
        assert "but 1 MB is --max-memory" in result.stderr
        assert ("fewer outputs (--no-recording, --no-figures)" in result.stderr) == (not extra)
        assert not (tmp_path / command).exists()


# ---------------------------------------------------------------------------------------------
# Starts


def test_robot_bodies_that_overlap_at_the_start_are_refused(raw4: dict) -> None:
    raw4["robots"][1]["pose"] = [0.07, 0.0, 0.0]              # r1 is at the origin
    err = _error(raw4)
    assert err.key_path == "robots[1].pose"
    assert err.reason == ("robot 'r2' starts with its body overlapping robot 'r1''s "
                          "(robots[0].pose): wheel-axis centres 0.070 m apart < 2 robot_radius "
                          "= 0.21 m")


def test_control_points_closer_than_the_security_distance_are_refused(raw4: dict) -> None:
    # bodies 0.3 m apart (> 0.21), control points 0.3 - 2 d = 0.1 m apart (< 0.6)
    raw4["robots"][3]["pose"] = [0.3, 0.0, math.pi]
    err = _error(raw4)
    assert err.key_path == "robots[3].pose"
    assert "robot 'r4' starts with its control point 0.100 m from robot 'r1''s " \
           "(robots[0].pose), closer than robot_security_distance 0.6 m" == err.reason


def test_starts_just_outside_both_distances_are_accepted(raw4: dict) -> None:
    raw4["robot_security_distance"] = 0.25
    raw4["robots"][3]["pose"] = [0.0, 0.2101, 0.0]            # bodies 0.2101 m apart
    with pytest.raises(ScenarioError, match="control point 0.210 m"):
        parse_scenario(raw4)
    raw4["robots"][3]["pose"] = [0.0, 0.2501, 0.0]
    assert parse_scenario(raw4).robots[3].pose == (0.0, 0.2501, 0.0)


def test_the_first_pair_in_robot_order_is_named(raw4: dict) -> None:
    raw4["robots"][2]["pose"] = [-2.0, 1.85, -0.6]            # near r2
    raw4["robots"][3]["pose"] = [0.05, 0.0, 0.0]              # near r1
    err = _error(raw4)
    assert err.key_path == "robots[2].pose" and "robot 'r2''s (robots[1].pose)" in err.reason


def test_starting_inside_an_obstacle_still_comes_first(raw4: dict) -> None:
    raw4["robots"][1]["pose"] = [0.05, 0.0, 0.0]
    raw4["robots"][2]["pose"] = [0.0, -2.0, 0.0]              # on the column
    err = _error(raw4)
    assert err.key_path == "robots[2].pose" and "obstacles[0]" in err.reason


# ---------------------------------------------------------------------------------------------
# Obstacles that overlap


def _square(x: float, y: float, half: float) -> dict:
    return {"kind": "polygon", "sigma": 0.2, "vertices": [[x - half, y - half], [x + half,
            y - half], [x + half, y + half], [x - half, y + half]]}


@pytest.mark.parametrize("obstacles, expected", [
    # two columns 0.5 m apart with sigma 0.3 each
    ([{"kind": "circle", "center": [10, 10], "sigma": 0.3},
      {"kind": "circle", "center": [10.5, 10], "sigma": 0.3}], ["obstacles[0] and obstacles[1]:"
                                                              " their surfaces are 0.500 m apart"]),
    # a disc of radius 1 against a square 0.3 m from its surface
    ([{"kind": "circle", "center": [10, 10], "sigma": 0.2, "radius": 1.0}, _square(12.3, 10, 1.0)],
     ["obstacles[0] and obstacles[1]: their surfaces are 0.300 m apart"]),
    # a plus sign: two crossing rectangles, neither has a vertex inside the other
    ([{"kind": "polygon", "sigma": 0.2, "vertices": [[8, 9.9], [12, 9.9], [12, 10.1], [8, 10.1]]},
      {"kind": "polygon", "sigma": 0.2, "vertices": [[9.9, 8], [10.1, 8], [10.1, 12], [9.9, 12]]}],
     ["obstacles[0] and obstacles[1]: their surfaces overlap"]),
    # the pairs are listed in order, the far one is not
    ([_square(10, 10, 0.5), _square(30, 30, 0.5), _square(11.2, 10, 0.5)],
     ["obstacles[0] and obstacles[2]: their surfaces are 0.200 m apart"]),
    # 0.45 m apart with sigma 0.2 + 0.2: clear
    ([_square(10, 10, 0.5), _square(11.45, 10, 0.5)], []),
])
def test_overlapping_security_regions_warn(raw4: dict, obstacles: list, expected: list) -> None:
    raw4["obstacles"] = obstacles
    warnings = scenario_warnings(parse_scenario(raw4))
    assert [w.split(", less")[0] for w in warnings] == expected
    assert all("through the union" in w for w in warnings)


def test_surface_distance_agrees_with_sampled_boundaries() -> None:
    rng = random.Random(3)
    for _ in range(200):
        a = _random_obstacle(rng)
        b = _random_obstacle(rng)
        sampled = min(max(obstacle_distance(b, p), 0.0) for p in _boundary(a))
        got = surface_distance(a, b)
        if got > 0:
            assert got == pytest.approx(sampled, abs=2e-3)
        else:
            assert sampled < 2e-2


def _random_obstacle(rng: random.Random) -> CircleObstacle | PolygonObstacle:
    cx, cy = rng.uniform(-3, 3), rng.uniform(-3, 3)
    if rng.random() < 0.4:
        return CircleObstacle((cx, cy), 0.1, rng.uniform(0.0, 1.0))
    k = rng.randint(3, 6)
    angles = sorted(rng.uniform(0, 2 * math.pi) for _ in range(k))
    r = rng.uniform(0.3, 1.5)
    return PolygonObstacle(tuple((cx + r * math.cos(t), cy + r * math.sin(t)) for t in angles), 0.1)


def _boundary(o: CircleObstacle | PolygonObstacle) -> list[tuple[float, float]]:
    if isinstance(o, CircleObstacle):
        return [(o.center[0] + o.radius * math.cos(t), o.center[1] + o.radius * math.sin(t))
                for t in (2 * math.pi * k / 2000 for k in range(2000))]
    v = o.vertices
    return [(v[i][0] + f * (v[(i + 1) % len(v)][0] - v[i][0]),
             v[i][1] + f * (v[(i + 1) % len(v)][1] - v[i][1]))
            for i in range(len(v)) for f in (k / 400 for k in range(400))]


@pytest.mark.parametrize("name", PAPER_CASES)
def test_no_shipped_config_warns(name: str) -> None:
    assert scenario_warnings(load_scenario(CONFIGS / f"{name}.yaml")) == []


def test_no_shipped_experiment_warns() -> None:
    for path in EXPERIMENTS:
        for spec in expand(load_experiment(path)):
            assert scenario_warnings(parse_scenario(spec.scenario)) == [], spec.label


def test_cli_check_prints_the_warning_and_succeeds() -> None:
    result = _fleet("check", str(CONFIGS / "paper-4-agents.yaml"), "--set",
                    "obstacles=[{kind: circle, center: [0, -2], sigma: 0.6}, "
                    "{kind: circle, center: [0.5, -2], sigma: 0.6}]")
    assert result.returncode == 0, result.stderr
    assert "ok: paper-4-agents" in result.stdout
    assert result.stderr.startswith("warning: obstacles[0] and obstacles[1]: their surfaces "
                                    "are 0.500 m apart")


# ---------------------------------------------------------------------------------------------
# Fast paths against brute force


def _components_reference(ids: list[str], edges: tuple[Edge, ...]) -> list[list[str]]:
    label = {i: i for i in ids}
    changed = True
    while changed:
        changed = False
        for e in edges:
            if e.a in label and e.b in label and label[e.a] != label[e.b]:
                low = min(label[e.a], label[e.b], key=ids.index)
                for node in ids:
                    if label[node] in (label[e.a], label[e.b]) and label[node] != low:
                        label[node] = low
                        changed = True
    groups: dict[str, list[str]] = {}
    for node in ids:
        groups.setdefault(label[node], []).append(node)
    return sorted(groups.values(), key=lambda g: ids.index(g[0]))


def test_graph_components_equal_a_simple_reference_on_random_graphs() -> None:
    rng = random.Random(7)
    for trial in range(300):
        n = rng.randint(1, 25)
        ids = [f"r{k}" for k in rng.sample(range(100), n)]
        edges = tuple(Edge(rng.choice(ids + ["ghost"]), rng.choice(ids))
                      for _ in range(rng.randint(0, 2 * n)))
        assert graph_components(ids, edges) == _components_reference(ids, edges), trial


def _random_fleet(rng: random.Random, n: int) -> dict:
    raw = copy.deepcopy(raw_config("paper-4-agents"))
    ids = [f"r{k}" for k in rng.sample(range(10 * n), n)]
    raw["robots"] = [{"id": rid, "pose": [3.0 * k, 50.0, 0.0], "z": [0.0, 0.0]}
                     for k, rid in enumerate(ids)]
    raw["leader"] = ids[0]
    pairs = {frozenset((ids[k], ids[rng.randrange(k)])) for k in range(1, n)}   # a tree
    for _ in range(rng.randint(0, 2 * n)):
        a, b = rng.sample(ids, 2)
        pairs.add(frozenset((a, b)))
    raw["graph"] = {"edges": [[*sorted(p), rng.choice([1.0, 0.5, 2.0])] for p in pairs]}
    return raw


def test_index_of_and_neighbours_agree_with_a_scan() -> None:
    rng = random.Random(11)
    for _ in range(40):
        s = parse_scenario(_random_fleet(rng, rng.randint(2, 30)))
        ids = [r.id for r in s.robots]
        for k, rid in enumerate(ids):
            assert s.index_of(rid) == k
            weights = {}
            for e in s.edges:
                if rid in (e.a, e.b):
                    weights[e.b if e.a == rid else e.a] = e.weight
            assert s.neighbours(rid) == tuple((r, weights[r]) for r in ids if r in weights)
        with pytest.raises(ValueError, match="'nobody' is not a robot"):
            s.index_of("nobody")
        assert s.neighbours("nobody") == ()


def test_cached_maps_stay_out_of_equality_and_repr() -> None:
    s = load_scenario(CONFIGS / "paper-10-agents.yaml")
    fresh = parse_scenario(scenario_to_dict(s))
    before = repr(s)
    s.neighbours("r2"), s.index_of("r3")
    assert s == fresh and hash(s) == hash(fresh) and repr(s) == before


def _first_close_pair_reference(points: list, limit: float) -> tuple[int, int, float] | None:
    for i in range(len(points)):
        for j in range(i):
            d = math.hypot(points[i][0] - points[j][0], points[i][1] - points[j][1])
            if d < limit:
                return j, i, d
    return None


def test_first_close_pair_equals_all_pairs() -> None:
    rng = random.Random(5)
    for trial in range(400):
        n = rng.randint(0, 60)
        spread = rng.choice([1.0, 5.0, 30.0])
        points = [(rng.uniform(-spread, spread), rng.uniform(-spread, spread)) for _ in range(n)]
        limit = rng.choice([0.1, 0.4, 1.0, 3.0])
        assert first_close_pair(points, limit) == _first_close_pair_reference(points, limit), \
            trial


def test_first_start_in_obstacle_equals_all_pairs() -> None:
    rng = random.Random(9)
    for trial in range(200):
        obstacles = tuple(_random_obstacle(rng) for _ in range(rng.randint(0, 5)))
        points = [(rng.uniform(-5, 5), rng.uniform(-5, 5)) for _ in range(rng.randint(0, 40))]
        expected = next(((i, j, obstacle_distance(o, p)) for i, p in enumerate(points)
                         for j, o in enumerate(obstacles) if obstacle_distance(o, p) <= o.sigma),
                        None)
        assert first_start_in_obstacle(points, obstacles) == expected, trial


def test_a_disconnected_large_fleet_is_named_briefly(raw4: dict) -> None:
    raw4["robots"] = [{"id": f"r{k}", "pose": [3.0 * k, 50.0, 0.0], "z": [0.0, 0.0]}
                      for k in range(1, 201)]
    raw4["graph"] = {"edges": []}
    err = _error(raw4)
    assert err.key_path == "graph.edges"
    assert "200 components: {r1}; {r2}" in err.reason and "(190 more)" in err.reason
    assert len(err.reason) < 300



# ---------------------------------------------------------------------------------------------
# YAML bounds: aliases, duplicate keys, huge integers, non-regular files, echoed values

BILLION_LAUGHS = "\n".join(
    ["a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    + [f"{b}: &{b} [{', '.join(['*' + a] * 9)}]" for a, b in zip("abcdefgh", "bcdefghi")]
    + ["name: *i", "robots: [*i]"]) + "\n"


def _cli_error(*args: str) -> str:
    """`fleet ARGS` exits 2 with one line and no traceback; that line."""
    done = _fleet(*args)
    assert done.returncode == 2, (done.returncode, done.stderr[-2000:])
    assert "Traceback" not in done.stderr and len(done.stderr.splitlines()) == 1, \
        done.stderr[-2000:]
    return done.stderr


def test_an_alias_bomb_is_refused_before_anything_is_built(tmp_path: Path) -> None:
    """A 2 KB "billion laughs" expands to ~10^9 nodes: refused from the node graph, at once
    (a bound of 10 s for the whole CLI call, start-up included, where it took over 60 s)."""
    path = tmp_path / "bomb.yaml"
    path.write_text(BILLION_LAUGHS)
    assert len(BILLION_LAUGHS) < 3000
    with pytest.raises(ScenarioError, match=r"its aliases would expand it to \d+ nodes from "
                       r"the \d+ written \(at most 100000 more\)"):
        load_scenario(path)
    for command in ("check", "sim"):
        done = subprocess.run([sys.executable, "-m", "orchestrator.cli", command, str(path)],
                              cwd=ROOT, capture_output=True, text=True, timeout=10)
        assert done.returncode == 2 and "its aliases would expand it" in done.stderr
        assert len(done.stderr) < 500


def test_aliases_that_reuse_a_block_are_still_fine(tmp_path: Path) -> None:
    """A block reused by an alias is no bomb: it reads as the block written out, as far as
    the validator (which names the unknown key); a document that contains itself is refused."""
    text = (CONFIGS / "paper-4-agents.yaml").read_text()
    aliased = tmp_path / "aliased.yaml"
    aliased.write_text(text.replace("edges: [[r1, r2],", "edges: [&first [r1, r2],", 1)
                       + "x-again: [*first, *first]\n")
    from protocol.scenario.loading import read_yaml
    assert read_yaml(aliased.read_text())["x-again"] == [["r1", "r2"], ["r1", "r2"]]
    with pytest.raises(ScenarioError, match=r"x-again: unknown key"):
        load_scenario(aliased)          # it loads as far as the validator, which names it
    with pytest.raises(Exception, match="an alias refers to a node that contains it"):
        read_yaml("a: &a [1, *a]")


def test_a_key_given_twice_is_refused_naming_both_lines(tmp_path: Path) -> None:
    text = (CONFIGS / "paper-4-agents.yaml").read_text()
    lines = text.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("duration:")) + 1
    path = tmp_path / "twice.yaml"
    path.write_text(text + "duration: 999\n")
    second = len(lines) + 1
    with pytest.raises(ScenarioError, match=rf"line {second}, column 1: duplicate key "
                       rf"'duration' \(also at line {first}\)"):
        load_scenario(path)
    nested = tmp_path / "nested.yaml"
    nested.write_text(text.replace("gains: {gamma: 1.0,", "gains: {gamma: 1.0, gamma: 2.0,", 1))
    with pytest.raises(ScenarioError, match=r"duplicate key 'gamma'"):
        load_scenario(nested)
    from protocol.scenario.loading import read_yaml       # a merge key may be overridden
    assert read_yaml("b: &b {x: 1, y: 2}\nm:\n  <<: *b\n  x: 3\n")["m"] == {"x": 3, "y": 2}


def test_integers_of_thousands_of_digits_are_one_line_errors(tmp_path: Path) -> None:
    huge = "9" * 5000
    path = tmp_path / "huge.yaml"
    path.write_text((CONFIGS / "paper-4-agents.yaml").read_text() + f"seed: {huge}\n")
    assert "an integer of 5000 digits (at most 50)" in _cli_error("check", str(path))
    line = _cli_error("check", str(CONFIGS / "paper-4-agents.yaml"), "--set", f"seed={huge}")
    assert "an integer of 5000 digits (at most 50)" in line and len(line) < 500
    hexadecimal = "0x" + "f" * 300          # 300 hex digits: a float overflows on it
    assert "an integer of 300 digits" in _cli_error("check", str(CONFIGS / "paper-3-line.yaml"),
                                                    "--set", f"duration={hexadecimal}")
    with pytest.raises(ScenarioError, match="must be a finite number, got an integer of"):
        from protocol.scenario.reader import read_number
        read_number(16 ** 300, "duration")
    experiment = CONFIGS / "experiments" / "sensor-noise.yaml"
    assert "an integer of 5000 digits" in _cli_error("check", str(experiment), "--set",
                                                     f"seed={huge}")


@pytest.mark.parametrize("special", ["/dev/zero", "/dev/null", "fifo", "folder"])
def test_a_file_that_is_not_regular_is_refused_without_reading_it(tmp_path: Path,
                                                                   special: str) -> None:
    """`/dev/zero` read until memory ran out; a FIFO nobody writes to would block the open."""
    if special == "fifo":
        path = tmp_path / "pipe.yaml"
        os.mkfifo(path)
    elif special == "folder":
        path = tmp_path / "a-folder.yaml"
        path.mkdir()
    else:
        path = Path(special)
    line = _cli_error("check", str(path))
    assert ("a folder" if special == "folder" else "not a regular file") in line, line
    with pytest.raises(ScenarioError):
        load_experiment(path)


def test_values_in_error_messages_are_quoted_short(tmp_path: Path, raw4: dict) -> None:
    """A 5 MB name or a pose of a million numbers is named by a prefix and its length."""
    import yaml
    raw = copy.deepcopy(raw4)
    raw["name"] = "x" * 5_000_000
    path = tmp_path / "long-name.yaml"
    path.write_text(yaml.safe_dump(raw))
    line = _cli_error("check", str(path))
    assert "... (5000000 characters)" in line and len(line) < 600
    raw = copy.deepcopy(raw4)
    raw["robots"][0]["pose"] = [0.5] * 1_000_000
    error = _error(raw)
    assert "... (1000000 items)" in str(error) and len(str(error)) < 600
    raw = copy.deepcopy(raw4)
    raw["robots"][0]["id"] = "R" * 100_000
    assert len(str(_error(raw))) < 600


# ---------------------------------------------------------------------------------------------
# Messages that point at the mistake


def test_a_misspelt_key_is_named_with_the_one_it_means(tmp_path: Path) -> None:
    text = (CONFIGS / "paper-4-agents.yaml").read_text()
    path = tmp_path / "gainz.yaml"
    path.write_text(text.replace("gains:", "gainz:", 1))
    with pytest.raises(ScenarioError, match=r"gains: missing required key \(is 'gainz' meant "
                       r"to be it\?\)"):
        load_scenario(path)
    path.write_text(text.replace("robot_radius:", "robot_raduis:", 1))   # one with a default
    with pytest.raises(ScenarioError, match=r"robot_raduis: unknown key \(did you mean "
                       r"'robot_radius'\? known here: "):
        load_scenario(path)


def test_an_error_about_what_a_set_wrote_is_blamed_on_the_set(tmp_path: Path) -> None:
    """A key a `--set` made, a value it set (in a list item too, addressed by index or by
    robot id), or anything under a key it made; an error elsewhere is the file's."""
    four = CONFIGS / "paper-4-agents.yaml"
    with pytest.raises(ScenarioError, match=r"paper-4-agents.yaml: gainz: unknown key \(did "
                       r"you mean 'gains'\?.*\) \(from --set 'gainz.gamma=2'\)$"):
        load_scenario(four, ["gainz.gamma=2"])
    for assignment, path in (("gains.gamma=-1", "gains.gamma"),
                             ("controller.neighbour_velocity=bogus",
                              "controller.neighbour_velocity"),
                             ("robots.0.gainz=1", r"robots\[0\].gainz"),
                             ("robots.r2.pose=[0, 1]", r"robots\[1\].pose"),
                             ("faults=[{model: nosuch}]", r"faults\[0\]")):
        with pytest.raises(ScenarioError, match=rf": {path}: .*\(from --set "
                           rf"{re.escape(repr(assignment))}\)$"):
            load_scenario(four, [assignment])
    broken = tmp_path / "broken.yaml"
    broken.write_text(four.read_text().replace("gamma: 1.0", "gamma: -1.0"))
    with pytest.raises(ScenarioError) as caught:        # the file's own error, with a --set
        load_scenario(broken, ["dt=0.05"])
    assert "gains.gamma" in str(caught.value) and "from --set" not in str(caught.value)


def test_an_experiment_given_to_run_or_sim_says_what_it_is() -> None:
    experiment = str(CONFIGS / "experiments" / "sensor-noise.yaml")
    for command in ("run", "sim"):
        line = _cli_error(command, experiment)
        assert "this is an experiment" in line and "fleet experiment FILE" in line, line


def test_a_placeholder_that_is_not_a_sweep_key_is_named(tmp_path: Path) -> None:
    text = (CONFIGS / "experiments" / "sensor-noise.yaml").read_text()
    base = str((CONFIGS / "experiments" / "sensor-noise.yaml").parent)
    typo = tmp_path / "typo.yaml"
    typo.write_text(text.replace("${noise_std_m}", "${noise_stdm}")
                    .replace("base: ../", f"base: {base}/../"))
    with pytest.raises(ScenarioError, match=r"faults: \$\{noise_stdm\} is not a sweep key "
                       r"\(the sweep has noise_std_m\); did you mean \$\{noise_std_m\}\?"):
        load_experiment(typo)
