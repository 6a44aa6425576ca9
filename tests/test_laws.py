"""The control law as a plug-in (`controller.law`): the shipped hard-switch law against the
paper's, a law of the user's own on the fleet of processes, and the errors for a law that cannot
be found or compiled."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import CONFIGS, ROOT
from engine.runner import simulate
from engine.metrics import compute_metrics
from orchestrator.run.fleet_run import run_fleet
from protocol.scenario.errors import ScenarioError
from protocol.scenario.loading import load_scenario

HARD_SWITCH = "controller.law=model.laws.hard_switch:robot_command"


def test_the_hard_switch_jumps_where_the_smooth_transition_does_not() -> None:
    """The paper's point, measured: the same 4-agent case with h switched at once has h only 0
    or 1, and commanded velocities that jump; with the smooth h(t) none jumps."""
    smooth = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=60"])
    hard = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=60", HARD_SWITCH])
    smooth_run, hard_run = simulate(smooth), simulate(hard)
    assert set(np.unique(hard_run.h)) == {0.0, 1.0}
    assert 0.0 < smooth_run.h.max() <= 1.0 and len(np.unique(smooth_run.h)) > 10
    smooth_m = compute_metrics(smooth, smooth_run.arrays(), smooth_run.wall_s)
    hard_m = compute_metrics(hard, hard_run.arrays(), hard_run.wall_s)
    assert smooth_m["velocity_jumps"] == 0 < hard_m["velocity_jumps"]
    assert hard_m["max_dv"] > 10 * smooth_m["max_dv"]
    # both laws avoid the same obstacles: the switch changes how, not whether
    assert hard_m["avoidance_activated"] == smooth_m["avoidance_activated"]


OWN_LAW = '''
import math


def robot_command(own, nbrs, ref, reading, tau_prev, gains):
    """Consensus and leader tracking only: no obstacle avoidance."""
    cons_x = 0.0
    cons_y = 0.0
    vel_x = 0.0
    vel_y = 0.0
    degree = 0.0
    for j in range(nbrs.count):
        w = nbrs.weight[j]
        cons_x += w * (own.alpha_v_x - nbrs.alpha_v_x[j])
        cons_y += w * (own.alpha_v_y - nbrs.alpha_v_y[j])
        vel_x += w * nbrs.alpha_dot_x[j]
        vel_y += w * nbrs.alpha_dot_y[j]
        degree += w
    if ref.is_leader:
        ad_x = -gains.gamma * (own.alpha_x - ref.m_x) + ref.m_dot_x - gains.k * cons_x
        ad_y = -gains.gamma * (own.alpha_y - ref.m_y) + ref.m_dot_y - gains.k * cons_y
    else:
        degree = max(degree, 1.0)
        ad_x = (vel_x - gains.k * cons_x) / degree
        ad_y = (vel_y - gains.k * cons_y) / degree
    v = own.cos * ad_x + own.sin * ad_y
    omega = (own.cos * ad_y - own.sin * ad_x) / gains.d
    return ad_x, ad_y, v, omega, 0.0, 0.0, False
'''


@pytest.fixture
def own_law(tmp_path, monkeypatch) -> str:
    """A law in a module of the user's own, outside the project, on PYTHONPATH (which the
    robot processes inherit)."""
    folder = tmp_path / "laws"
    folder.mkdir()
    (folder / "plain_consensus.py").write_text(OWN_LAW)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setenv("PYTHONPATH", str(folder))
    return "controller.law=plain_consensus:robot_command"


@pytest.mark.parametrize("law", ["hard_switch", "own"])
def test_the_lockstep_fleet_equals_fleet_sim_for_another_law(tmp_path, own_law, law) -> None:
    override = HARD_SWITCH if law == "hard_switch" else own_law
    # the polygons case avoids from 1.75 s on (the paper's law and the hard switch alike)
    s = load_scenario(CONFIGS / "paper-5-polygons.yaml", ["duration=6", override])
    reference = simulate(s)
    run_fleet(s, tmp_path / "run", show_progress=False)
    with np.load(tmp_path / "run" / "trajectory.npz") as fleet:
        for key in ("pose", "alpha_v", "cmd", "cmd_applied", "h"):
            np.testing.assert_array_equal(fleet[key], getattr(reference, key), err_msg=key)
    if law == "own":      # no avoidance: h stays 0 where the paper's law avoids
        assert not reference.h.any()
    else:
        assert reference.h.max() == 1.0


BROKEN_LAWS = {
    "calls_a_helper": '''
def helper(x):
    return 2.0 * x


def robot_command(own, nbrs, ref, reading, tau_prev, gains):
    v = helper(own.alpha_x)
    return 0.0, 0.0, v, 0.0, 0.0, 0.0, False
''',
    "returns_three": '''
def robot_command(own, nbrs, ref, reading, tau_prev, gains):
    return 0.0, 0.0, 0.0
''',
}


@pytest.mark.parametrize("name, words", [("calls_a_helper", "does not compile with numba"),
                                         ("returns_three", "not the 7 values")])
def test_a_law_numba_cannot_run_is_refused_naming_the_key(tmp_path, monkeypatch, name,
                                                          words) -> None:
    (tmp_path / f"{name}.py").write_text(BROKEN_LAWS[name])
    monkeypatch.syspath_prepend(str(tmp_path))
    s = load_scenario(CONFIGS / "paper-4-agents.yaml",
                      ["duration=1", f"controller.law={name}:robot_command"])
    with pytest.raises(ScenarioError) as err:
        simulate(s)
    assert err.value.key_path == "controller.law" and words in err.value.reason


@pytest.mark.parametrize("law, words", [
    ("no_such_module_here:robot_command", "no module"),
    ("model.laws.paper:no_such_function", "has no function"),
    ("model.laws.paper", "package.module:function"),
])
def test_a_law_that_cannot_be_found_is_a_one_line_error(tmp_path, law, words) -> None:
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "sim",
                           str(CONFIGS / "paper-4-agents.yaml"), "--set", f"controller.law={law}",
                           "--set", "duration=1", "--no-recording", "--no-figures", "--out",
                           str(tmp_path / "out")], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2, done.stderr
    assert "controller.law" in done.stderr and words in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_the_law_file_is_shown_to_users() -> None:
    """docs/laws.md's example law is the module the test above runs on the fleet."""
    doc = (ROOT / "docs" / "laws.md").read_text()
    assert textwrap.dedent(OWN_LAW).strip() in doc
