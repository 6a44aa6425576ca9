"""Generated scenarios: valid for `fleet check` as written, starts clear, graphs connected with
the chosen degree, obstacles clear of the starts and of each other."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import ROOT
from protocol.scenario.errors import ScenarioError
from protocol.scenario.parse import parse_scenario
from protocol.scenario.preflight import control_points, scenario_warnings
from protocol.scenario.generators import (SHAPES, GeneratorSpec, generate, nearest_graph,
                                          scenario_yaml)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("robots", [1, 2, 5, 150])
@pytest.mark.parametrize("obstacles", [0, 4])
def test_generated_scenarios_are_valid_and_read_back_unchanged(shape: str, robots: int,
                                                               obstacles: int) -> None:
    spec = GeneratorSpec(shape, robots, degree=3, obstacles=obstacles, seed=robots)
    data = generate(spec)
    text = scenario_yaml(data, "a comment")
    assert yaml.safe_load(text) == data
    s = parse_scenario(yaml.safe_load(text))       # refuses overlapping or too close starts
    assert len(s.robots) == robots and len(s.obstacles) == obstacles
    assert scenario_warnings(s) == []
    degree = {r: 0 for r in s.robot_ids}
    for e in s.edges:
        degree[e.a] += 1
        degree[e.b] += 1
    assert min(degree.values()) >= min(3, robots - 1)
    alpha = np.array(control_points(s))
    for o in s.obstacles:
        clearance = np.hypot(*(alpha - o.center).T).min() if robots else math.inf
        assert clearance > o.sigma + s.robot_security_distance
    # every virtual agent alpha - z starts on the reference's start point (formed up)
    z = np.array([r.z for r in s.robots])
    assert np.allclose(alpha - z, alpha[0] - z[0], atol=1e-5)


def test_formations_keep_the_spacing() -> None:
    for shape in SHAPES:
        data = generate(GeneratorSpec(shape, 200, spacing=0.8, seed=1))
        z = np.array([r["z"] for r in data["robots"]])
        d = np.hypot(z[:, None, 0] - z[None, :, 0], z[:, None, 1] - z[None, :, 1])
        np.fill_diagonal(d, np.inf)
        assert d.min() >= 0.8 - 1e-5, shape
    ring = generate(GeneratorSpec("ring", 12, degree=2))
    assert len(ring["graph"]["edges"]) == 12          # a ring graph: each linked to 2


def test_components_are_joined_into_one_graph() -> None:
    z = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [11.0, 0.0], [30.0, 5.0]])
    edges = nearest_graph(z, 1)
    assert (0, 1) in edges and (2, 3) in edges
    assert len(edges) == 4                             # two joins: a tree


def test_generation_depends_on_the_seed_only() -> None:
    spec = GeneratorSpec("random-geometric", 60, obstacles=3, seed=7)
    assert generate(spec) == generate(spec)
    assert generate(spec) != generate(GeneratorSpec("random-geometric", 60, obstacles=3,
                                                    seed=8))


def test_a_spacing_the_starts_would_refuse_is_an_error() -> None:
    with pytest.raises(ScenarioError, match="spacing"):
        generate(GeneratorSpec("grid", 10, spacing=0.3))


def test_fleet_generate_writes_a_file_fleet_check_accepts(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-m", "orchestrator.cli", "generate", "shape",
                          "--robots", "40", "--outline", "0,0;4,0;4,2;0,2", "--obstacles", "2",
                          "--reference", "line"], capture_output=True, text=True, timeout=120,
                         env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    (tmp_path / "big.yaml").write_text(out.stdout)
    check = subprocess.run([sys.executable, "-m", "orchestrator.cli", "check", "big.yaml"],
                           capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert check.returncode == 0, check.stderr
    assert "ok: shape-40: 40 robots" in check.stdout and "2 obstacles" in check.stdout
    assert check.stderr == ""


def test_scenario_yaml_of_a_run_folder_reads_back_the_same_scenario(tmp_path: Path) -> None:
    from conftest import CONFIGS, PAPER_CASES
    from orchestrator.outputs.results import write_scenario
    from protocol.scenario.loading import load_scenario
    generated = generate(GeneratorSpec("random-geometric", 50, obstacles=2, seed=3))
    generated["robots"][1]["id"] = "on"          # YAML 1.1 would read it as true unquoted
    generated["graph"]["edges"] = [[("on" if x == "r2" else x) for x in e]
                                   for e in generated["graph"]["edges"]]
    generated["robots"][2]["pose"][0] = 1e-7     # repr 1e-07: a string to YAML 1.1
    cases = [load_scenario(CONFIGS / f"{name}.yaml") for name in PAPER_CASES]
    cases.append(parse_scenario(generated))
    for s in cases:
        write_scenario(tmp_path, s)
        assert load_scenario(tmp_path / "scenario.yaml") == s
