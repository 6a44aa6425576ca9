"""Experiments end to end (a small sweep, both engines) and the pure checker."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

from conftest import CONFIGS, ROOT, wait_for
from orchestrator.experiments.checker import CheckOptions, check
from orchestrator.experiments.experiment import expand, load_experiment, run_experiment
from protocol.scenario.parse import parse_scenario
from engine.runner import simulate
from orchestrator.run.history import read_history
from protocol.scenario.errors import ScenarioError
from protocol.scenario.loading import load_scenario

SMALL = """
name: small
base: {base}
set: {{duration: 6}}
faults:
  - {{model: loss, probability: "${{loss}}", kinds: [state], start: 1, stop: 3}}
sweep: {{loss: [0.0, 0.5]}}
repetitions: 2
magnitude: loss
metrics: [final_formation_spread, max_dv]
"""


def _write(tmp_path, text: str):
    path = tmp_path / "exp.yaml"
    path.write_text(text.format(base=CONFIGS / "paper-3-line.yaml"))
    return path


def test_small_sweep_end_to_end_as_lockstep_fleets(tmp_path) -> None:
    exp = load_experiment(_write(tmp_path, SMALL.replace("set: {{duration: 6}}",
                                                         "set: {{duration: 4}}")))
    assert [s.label for s in expand(exp)] == ["loss=0.0_seed=0", "loss=0.0_seed=1",
                                             "loss=0.5_seed=0", "loss=0.5_seed=1"]
    result = subprocess.run([sys.executable, "-m", "orchestrator.cli", "experiment",
                             str(tmp_path / "exp.yaml"), "--out", str(tmp_path / "out"),
                             "--workers", "2"], cwd=ROOT, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    rows = list(csv.DictReader(open(tmp_path / "out" / "results.csv")))
    assert len(rows) == 4 and {r["loss"] for r in rows} == {"0.0", "0.5"}
    assert all(r["check.no_collision"] == "True" for r in rows)
    assert (tmp_path / "out" / "plots" / "max_dv.png").stat().st_size > 5000
    history = [json.loads(line) for line in
               open(tmp_path / "out" / "runs" / "loss=0.5_seed=1" / "history.jsonl")]
    assert history[0]["event"] == "fault" and history[0]["params"] == {"probability": 0.5}
    # the same seed replays bit for bit; a different seed differs
    with np.load(tmp_path / "out" / "runs" / "loss=0.5_seed=1" / "trajectory.npz") as a:
        spec = [s for s in expand(exp) if s.label == "loss=0.5_seed=1"][0]
        from protocol.scenario.parse import parse_scenario
        again = simulate(parse_scenario(spec.scenario)).arrays()
        assert np.array_equal(a["pose"], again["pose"])
        with np.load(tmp_path / "out" / "runs" / "loss=0.5_seed=0" / "trajectory.npz") as b:
            assert not np.array_equal(a["pose"], b["pose"])


def test_small_sweep_with_the_fleet_engine_matches_the_sim_engine(tmp_path) -> None:
    exp = load_experiment(_write(tmp_path, SMALL.replace("repetitions: 2", "repetitions: 1")
                                 .replace("[0.0, 0.5]", "[0.5]")))
    run_experiment(exp, tmp_path / "fleet", engine="fleet", progress=False)
    run_experiment(exp, tmp_path / "sim", engine="sim", progress=False)
    label = "loss=0.5_seed=0"
    with np.load(tmp_path / "fleet" / "runs" / label / "trajectory.npz") as f, \
            np.load(tmp_path / "sim" / "runs" / label / "trajectory.npz") as s:
        for key in s.files:
            if key != "robots":
                np.testing.assert_allclose(f[key], s[key], rtol=0, atol=1e-9, err_msg=key)
    checks = json.loads((tmp_path / "fleet" / "runs" / label / "check.json").read_text())
    names = {c["name"]: c["passed"] for c in checks}
    assert names["runtime_lost_nothing"] is True and names["every_process_ended"] is True
    # the fault's window is in both histories as the nemesis' operations, the fleet's written
    # live as the world's progress reached its steps: the same start and end
    windows = {}
    for engine in ("fleet", "sim"):
        ops = [(e["type"], e["f"], e["fault"], e["at"], e["step"], e["kinds"])
               for e in read_history(tmp_path / engine / "runs" / label / "history.jsonl")
               if e.get("action") == "network_fault"]
        windows[engine] = ops
    # typed operations, as the process faults' are: each edge an invoke and its ok
    assert windows["fleet"] == windows["sim"] == [
        (t, "start", 0, 1.0, 40, ["state"]) for t in ("invoke", "ok")] + [
        (t, "end", 0, 3.0, 120, ["state"]) for t in ("invoke", "ok")]


def test_experiment_errors_name_the_key(tmp_path) -> None:
    with pytest.raises(ScenarioError, match="magnitude: 'latency' is not a sweep parameter"):
        load_experiment(_write(tmp_path, SMALL.replace("magnitude: loss", "magnitude: latency")))
    with pytest.raises(ScenarioError, match=r"faults\[0\]: probability must be in \[0, 1\]"):
        load_experiment(_write(tmp_path, SMALL.replace("[0.0, 0.5]", "[0.0, 1.5]")))
    with pytest.raises(ScenarioError, match="unknown key"):
        load_experiment(_write(tmp_path, SMALL + "colour: red\n"))


def _arrays(s, spread_after: float, heal_index: int):
    """A synthetic run: virtual agents apart by `spread_after` until `heal_index`, then
    together; no contact, smooth commands."""
    steps, n = s.steps, len(s.robots)
    t = np.arange(steps) * s.dt
    alpha_v = np.zeros((steps, n, 2))
    alpha_v[:heal_index, 0, 0] = spread_after
    pose = np.zeros((steps, n, 3))
    pose[:, :, 0] = np.arange(n) * 3.0
    return {"t": t, "pose": pose, "alpha": pose[..., :2], "alpha_v": alpha_v,
            "cmd": np.zeros((steps, n, 2)), "h": np.zeros((steps, n)),
            "clearance": np.ones((steps, n)), "reference": np.zeros((steps, 2)),
            "exact_rounds": np.ones(steps, int)}


def _fault(start: float, stop: float | None) -> list[dict]:
    """A network fault as a history written before its windows were typed operations held it:
    the plan, and one entry per edge of its window (type start, end; no end: open when the
    run ends). The checker still reads these; tests/test_robustness.py writes the typed ones."""
    op = {"event": "nemesis", "action": "network_fault", "fault": 0, "model": "loss"}
    return [{"event": "fault", "model": "loss", "start": start, "stop": stop},
            {**op, "type": "start", "at": start},
            *([{**op, "type": "end", "at": stop}] if stop is not None else [])]


def _op(type_: str, action: str, robot: str, at: float, **done) -> dict:
    """A nemesis entry of history.jsonl (orchestrator/run/nemesis.py Op.line)."""
    return {"event": "nemesis", "type": type_, "action": action, "robot": robot,
            "step": round(at / 0.025), "index": 0, "at": at, "wall": 0.0, "pid": 1,
            "signal": None, "state": None, "result": "", **done}


def test_checker_properties_against_a_synthetic_history() -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=40", "obstacles=[]"])
    history = [*_fault(5.0, 10.0),
               {"event": "messages", "links": [{"key": "fleet/x/robot/r1/state", "to": "r2",
                                                "sent": 10, "received": 9, "rejected": 0}]},
               {"event": "processes", "exit_codes": {"world": 0, "r1": 0, "r2": -9, "r3": 0}}]
    by_name = {p.name: p for p in check(s, history, _arrays(s, 1.0, int(25 / s.dt)),
                                        CheckOptions(reconverge_within=20.0))}
    assert by_name["no_collision"].passed and by_name["clearance"].passed
    assert by_name["reconverges"].passed is True
    assert by_name["reconverges"].figure == pytest.approx(15.0, abs=s.dt)
    assert by_name["runtime_lost_nothing"].passed is False
    assert by_name["every_process_ended"].passed is False
    # r2's SIGKILL exit is expected once the nemesis killed it (a kill it only invoked is not)
    invoked = history + [_op("invoke", "kill", "r2", 20.0)]
    by_name = {p.name: p for p in check(s, invoked, _arrays(s, 1.0, int(25 / s.dt)))}
    assert by_name["every_process_ended"].passed is False
    killed = invoked + [_op("ok", "kill", "r2", 20.0, signal="SIGKILL")]
    by_name = {p.name: p for p in check(s, killed, _arrays(s, 1.0, int(25 / s.dt)))}
    assert by_name["every_process_ended"].passed is True
    assert by_name["runtime_lost_nothing"].passed is True      # r2 was away: not counted
    late = {p.name: p for p in check(s, _fault(5.0, 10.0), _arrays(s, 1.0, int(35 / s.dt)))}
    assert late["reconverges"].passed is False
    none = {p.name: p for p in check(s, [], _arrays(s, 0.0, 0))}
    assert none["reconverges"].passed is None
    assert [p.name for p in check(s, [], _arrays(s, 0.0, 0))] == [
        "no_collision", "clearance", "reconverges", "no_velocity_jump_outside_faults",
        "formation_holds"]


def test_each_checker_property_reads_the_history_it_names() -> None:
    """The properties one by one against hand-written histories: the world's account, only in
    a fleet's history (its `processes` entry), decides process_faults_as_planned."""
    from orchestrator.experiments.checker import (Recorded, graph_stayed_connected,
                                      process_faults_as_planned)
    s = load_scenario(CONFIGS / "paper-3-line.yaml", [
        "duration=10", "on_robot_loss.action=continue",
        "process_events=[{action: kill, robot: r2, at: 2}, {action: restart, robot: r2, at: 4}]"])
    arrays = _arrays(s, 0.0, 0)
    world = [{"event": "world", "what": "robot_lost", "robot": "r2", "step": 80},
             {"event": "world", "what": "graph_disconnected", "step": 80,
              "components": [["r1"], ["r3"]]},
             {"event": "world", "what": "robot_rejoined", "robot": "r2", "step": 160}]
    ended = [{"event": "processes", "exit_codes": {}}]
    assert process_faults_as_planned(Recorded(s, world, arrays)) is None     # not a fleet
    planned = process_faults_as_planned(Recorded(s, world + ended, arrays))
    assert planned is not None and planned.passed is True and planned.figure == 2
    missed = process_faults_as_planned(Recorded(s, world[:2] + ended, arrays))
    assert missed is not None and missed.passed is False
    apart = graph_stayed_connected(Recorded(s, world, arrays))
    assert apart is not None and apart.passed is False and "[['r1'], ['r3']]" in apart.detail
    assert graph_stayed_connected(Recorded(s, world[:1], arrays)) is None


def test_a_robot_away_is_a_fault_window_until_it_is_back() -> None:
    from orchestrator.experiments.checker import fault_windows
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=40"])
    ops = [_op("invoke", "freeze", "r2", 5.0), _op("ok", "freeze", "r2", 5.0),
           _op("ok", "thaw", "r2", 9.0), _op("ok", "kill", "r3", 12.0),
           _op("fail", "kill", "r1", 13.0, result="already gone")]   # did not happen
    history = [*_fault(1.0, None), *ops]
    assert sorted(fault_windows(history, s)) == [(1.0, 40.0), (5.0, 9.0), (12.0, 40.0)]
    history = [*ops, _op("ok", "restart", "r3", 20.0)]
    assert sorted(fault_windows(history, s)) == [(5.0, 9.0), (12.0, 20.0)]
    by_name = {p.name: p for p in check(s, history, _arrays(s, 1.0, int(25 / s.dt)))}
    assert by_name["reconverges"].passed is True            # 5 s after the restart at 20 s
    assert by_name["reconverges"].figure == pytest.approx(5.0, abs=s.dt)


def test_each_repetition_draws_its_own_sensor_noise_unless_the_experiment_fixes_it(
        tmp_path) -> None:
    from protocol.scenario.parse import parse_scenario
    noisy = SMALL.replace("set: {{duration: 6}}", "set: {{duration: 6, obstacles: [], "
                          "sensing.mode: range_finder, sensing.noise_std: 0.01}}")
    specs = expand(load_experiment(_write(tmp_path, noisy)))
    assert [parse_scenario(s.scenario).sensing.seed for s in specs] == [0, 1, 0, 1]
    fixed = noisy.replace("sensing.noise_std: 0.01", "sensing.noise_std: 0.01, sensing.seed: 7")
    specs = expand(load_experiment(_write(tmp_path, fixed)))
    assert [parse_scenario(s.scenario).sensing.seed for s in specs] == [7, 7, 7, 7]
    assert [parse_scenario(s.scenario).seed for s in specs] == [0, 1, 0, 1]


SELECTED = """
name: pick
base: {base}
set: {{duration: 6, on_robot_loss.action: continue}}
process_events:
  - {{action: kill, robot: "@random_follower", at: 2}}
  - {{action: restart, robot: "@random_follower", at: 4}}
faults:
  - {{model: loss, probability: 0.5, senders: ["@leader"], receivers: ["@random_robot:x"]}}
repetitions: 12
"""


def test_selectors_pick_a_robot_per_seed_purely(tmp_path) -> None:
    from protocol.scenario.parse import parse_scenario
    path = tmp_path / "pick.yaml"
    path.write_text(SELECTED.format(base=CONFIGS / "paper-4-agents.yaml"))
    first = [parse_scenario(spec.scenario) for spec in expand(load_experiment(path))]
    again = [parse_scenario(spec.scenario) for spec in expand(load_experiment(path))]
    assert first == again                                      # pure: the same draw
    picked = [s.process_events[0].robot for s in first]
    assert all(s.process_events[1].robot == p for s, p in zip(first, picked))  # one robot
    assert set(picked) <= {"r2", "r3", "r4"} and len(set(picked)) >= 2      # seed changes it
    assert all(s.faults[0].senders == ("r1",) for s in first)
    assert {s.faults[0].receivers[0] for s in first} <= {"r1", "r2", "r3", "r4"}
    path.write_text(SELECTED.format(base=CONFIGS / "paper-4-agents.yaml")
                    .replace("@random_robot:x", "@someone"))
    with pytest.raises(ScenarioError) as info:
        load_experiment(path)
    assert info.value.key_path == "faults[0].receivers[0]" and "unknown selector" in str(
        info.value) and str(path) in str(info.value)


def test_checker_flags_corruption_the_decoder_accepted() -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=10", "obstacles=[]"])
    row = {"key": "fleet/x/robot/r1/state", "to": "r2", "sent": 10, "received": 10,
           "rejected": 3, "rejected_by": {"checksum": 3}}
    ok = {p.name: p for p in check(s, [{"event": "messages", "links": [row]}],
                                   _arrays(s, 0.0, 0))}
    assert ok["corruption_always_detected"].passed is True
    row = {**row, "rejected_by": {"checksum": 2, "undetected": 1}}
    bad = {p.name: p for p in check(s, [{"event": "messages", "links": [row]}],
                                    _arrays(s, 0.0, 0))}
    assert bad["corruption_always_detected"].passed is False
    assert bad["corruption_always_detected"].figure == 1


CRASH = """
name: crash
base: {base}
set: {{duration: 7, on_robot_loss.action: continue,
      graph.edges: [[r1, r2], [r2, r3], [r3, r4]]}}
process_events:
  - {{action: kill, robot: r2, at: 2}}
  - {{action: restart, robot: r2, at: 4}}
check: {{reconverge_within: 3}}
"""


def test_the_checker_reports_a_killed_and_restarted_follower(tmp_path) -> None:
    """Lockstep fleet: the nemesis kills r2 (the path graph falls apart) and restarts it;
    the history and the checker say all of it."""
    path = tmp_path / "crash.yaml"
    path.write_text(CRASH.format(base=CONFIGS / "paper-4-agents.yaml"))
    (row,) = run_experiment(load_experiment(path), tmp_path / "out", progress=False)
    run = tmp_path / "out" / "runs" / "seed=0"
    checks = {c["name"]: c for c in json.loads((run / "check.json").read_text())}
    assert checks["process_faults_as_planned"]["passed"] is True
    assert checks["graph_stayed_connected"]["passed"] is False
    assert "[['r1'], ['r3', 'r4']]" in checks["graph_stayed_connected"]["detail"]
    assert checks["every_process_ended"]["passed"] is True      # the killed one is expected
    assert checks["runtime_lost_nothing"]["passed"] is True
    assert checks["reconverges"]["passed"] is not None           # judged after the restart
    history = [json.loads(line) for line in open(run / "history.jsonl")]
    nemesis = [(h["type"], h["action"], h["robot"], h["step"], h["index"]) for h in history
               if h["event"] == "nemesis"]
    assert nemesis == [("invoke", "kill", "r2", 80, 0), ("ok", "kill", "r2", 80, 0),
                       ("invoke", "restart", "r2", 160, 1), ("ok", "restart", "r2", 160, 1)]
    killed, restarted = [h for h in history if h["event"] == "nemesis" and h["type"] == "ok"]
    assert "SIGKILL" in killed["result"] and killed["signal"] == "SIGKILL"
    pids = json.loads((run / "pids.json").read_text())
    assert killed["pid"] == pids["r2"] and restarted["pid"] == pids["r2.restart"]
    assert [h["event"] for h in history][-4:] == ["world", "messages", "processes", "check"]
    seen = [(h["what"], h.get("robot"), h["step"]) for h in history if h["event"] == "world"]
    assert seen == [("robot_lost", "r2", 80), ("graph_disconnected", None, 80),
                    ("robot_rejoined", "r2", 160)]
    assert row["check.process_faults_as_planned"] is True


def _fleet(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def _table(path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))



def test_an_interrupted_sweep_keeps_its_finished_runs_and_resume_completes_it(tmp_path) -> None:
    """results.csv grows as runs finish; SIGINT (as a terminal's Ctrl-C, to the whole process
    group) leaves the finished runs in it; --resume skips them and ends with the table of an
    uninterrupted sweep (the same rows in the same order; `run_s` is wall time)."""
    path = _write(tmp_path, SMALL.replace("set: {{duration: 6}}",
                                          "set: {{duration: 150}}\nengine: sim"))
    out = tmp_path / "out"
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "experiment",
                                 str(path), "--out", str(out), "--workers", "1"], cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=err, text=True,
                                start_new_session=True)
    try:
        wait_for(lambda: (out / "results.csv").exists() and _table(out / "results.csv")
                  or proc.poll() is not None, 180, "the first finished run")
        assert proc.poll() is None, err_path.read_text()
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(60) == 130, err_path.read_text()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    assert "run again with --resume" in err_path.read_text()
    kept = _table(out / "results.csv")
    labels = [s.label for s in expand(load_experiment(path))]
    assert 1 <= len(kept) < 4 and [r["label"] for r in kept] == labels[:len(kept)]
    from orchestrator.outputs.results import read_status
    assert all(read_status(out / "runs" / r["label"])["status"] == "completed" for r in kept)
    made = {r["label"]: (out / "runs" / r["label"] / "trajectory.npz").stat().st_mtime_ns
            for r in kept}

    resumed = run_experiment(load_experiment(path), out, workers=1, progress=False,
                             resume=True)
    assert [r["label"] for r in resumed] == labels
    assert all((out / "runs" / label / "trajectory.npz").stat().st_mtime_ns == mtime
               for label, mtime in made.items())                 # not run again
    run_experiment(load_experiment(path), tmp_path / "whole", workers=1, progress=False)
    whole = _table(tmp_path / "whole" / "results.csv")
    final = _table(out / "results.csv")
    assert list(final[0]) == list(whole[0])
    assert [{k: v for k, v in r.items() if k != "run_s"} for r in final] == \
        [{k: v for k, v in r.items() if k != "run_s"} for r in whole]
    assert [r["run_s"] for r in final[:len(kept)]] == [r["run_s"] for r in kept]


def test_resume_runs_again_what_changed_or_did_not_complete(tmp_path) -> None:
    path = _write(tmp_path, SMALL.replace("set: {{duration: 6}}",
                                          "set: {{duration: 2}}\nengine: sim"))
    out = tmp_path / "out"
    exp = load_experiment(path)
    run_experiment(exp, out, workers=1, progress=False)
    from orchestrator.experiments.experiment import completed_row
    from orchestrator.outputs.results import write_status
    specs = expand(exp)
    assert all(completed_row(s, out / "runs" / s.label, "sim", exp.metrics) for s in specs)
    write_status(out / "runs" / specs[1].label, "interrupted", 10, 80, engine="sim")
    assert completed_row(specs[1], out / "runs" / specs[1].label, "sim", exp.metrics) is None
    assert completed_row(specs[0], out / "runs" / specs[0].label, "fleet", exp.metrics) is None
    longer = load_experiment(path, ["duration=3"])           # another scenario: run again
    assert all(completed_row(s, out / "runs" / s.label, "sim", longer.metrics) is None
               for s in expand(longer))
    rows = run_experiment(exp, out, workers=1, progress=False, resume=True)
    assert len(rows) == 4 and rows[1]["run_s"] is not None
    from orchestrator.outputs.results import read_status
    assert read_status(out / "runs" / specs[1].label)["status"] == "completed"


def test_experiment_set_only_and_dry_run(tmp_path, capsys) -> None:
    from orchestrator.cli import main
    path = _write(tmp_path, SMALL.replace("metrics:", "engine: sim\nmetrics:"))
    out = tmp_path / "out"
    assert main(["experiment", str(path), "--out", str(out), "--dry-run"]) == 0
    shown = capsys.readouterr().out.splitlines()
    assert "4 runs (sim engine)" in shown[0] and "dry run" in shown[0]
    assert [line.strip() for line in shown[1:]] == ["loss=0.0_seed=0", "loss=0.0_seed=1",
                                                    "loss=0.5_seed=0", "loss=0.5_seed=1"]
    assert not out.exists()                                   # nothing was run
    assert main(["experiment", str(path), "--dry-run", "--only", "loss=0.5*"]) == 0
    assert [line.strip() for line in capsys.readouterr().out.splitlines()[1:]] == \
        ["loss=0.5_seed=0", "loss=0.5_seed=1"]
    assert main(["experiment", str(path), "--dry-run", "--only", "loss=0.9*"]) == 2
    err = capsys.readouterr().err
    assert f"{path}: --only 'loss=0.9*': no run's label matches" in err
    assert main(["experiment", str(path), "--dry-run", "--set", "duration=-1"]) == 2
    assert "run loss=0.0_seed=0: duration: must be > 0" in capsys.readouterr().err
    assert main(["experiment", str(path), "--dry-run", "--set", "duration"]) == 2
    assert "expected key.path=value" in capsys.readouterr().err

    result = _fleet("experiment", str(path), "--out", str(out), "--workers", "1",
                    "--only", "loss=0.5*", "--set", "duration=2",
                    "--set", "controller.transition=literal")
    assert result.returncode == 0, result.stderr
    rows = _table(out / "results.csv")
    assert [r["label"] for r in rows] == ["loss=0.5_seed=0", "loss=0.5_seed=1"]
    assert sorted(p.name for p in (out / "runs").iterdir()) == [r["label"] for r in rows]
    from orchestrator.outputs.results import read_status
    s = load_scenario(out / "runs" / "loss=0.5_seed=1" / "scenario.yaml")
    assert s.duration == 2 and s.controller.transition == "literal"
    assert dict(s.faults[0].params) == {"probability": 0.5}     # the experiment's own part
    assert read_status(out / "runs" / "loss=0.5_seed=1")["steps"] == 80
    # off a terminal: a plain line per failed run and a few progress lines with the rate
    assert "\r" not in result.stderr
    assert re.search(r"^  2/2 runs \[\d\d:\d\d<00:00, .+(run/s|s/run)\]$", result.stderr,
                     re.M), result.stderr


def test_the_fleet_engine_shows_the_sweep_and_each_runs_steps(tmp_path) -> None:
    path = _write(tmp_path, SMALL.replace("repetitions: 2", "repetitions: 1"))
    result = _fleet("experiment", str(path), "--out", str(tmp_path / "out"), "--engine",
                    "fleet", "--only", "loss=0.5*", "--set", "duration=2")
    assert result.returncode == 0, result.stderr
    lines = result.stderr.splitlines()
    assert lines[0] == "  [1/1] loss=0.5_seed=0: running"
    assert re.fullmatch(r"  80/80 steps \[\d\d:\d\d<00:00, .+step/s\]", lines[-2]), lines
    assert re.fullmatch(r"  1/1 runs \[\d\d:\d\d<00:00, .+\]", lines[-1]), lines
    assert len(lines) <= 5


def test_experiment_help_names_every_option(capsys) -> None:
    from orchestrator.cli import build_parser
    with pytest.raises(SystemExit):
        build_parser().parse_args(["experiment", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for option in ("--set KEY=VALUE", "--only PATTERN", "--resume", "--dry-run", "--engine",
                   "--workers", "--out"):
        assert option in text, option
    assert "ETA" in text and "interrupted sweep keeps what finished" in text


def test_check_validates_every_run_of_an_experiment(tmp_path, capsys) -> None:
    from orchestrator.cli import main
    for path in sorted((CONFIGS / "experiments").glob("*.yaml")):
        assert main(["check", str(path)]) == 0, capsys.readouterr().err
        exp = load_experiment(path)
        assert capsys.readouterr().out.strip().startswith(
            f"{path}: ok: experiment {exp.name}: {len(expand(exp))} runs ({exp.engine} engine)")
    path = _write(tmp_path, SMALL)
    assert main(["check", str(path), "--set", "duration=2"]) == 0
    assert "4 runs (fleet engine), 80 steps each" in capsys.readouterr().out
    bad = _write(tmp_path, SMALL.replace("[0.0, 0.5]", "[0.0, 1.5]"))
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"fleet check: error: {bad}: run loss=1.5_seed=0: faults[0]: probability "
                   "must be in [0, 1], got 1.5")
    assert main(["check", str(path), "--set", "controller.colour=red"]) == 2
    assert f"{path}: run loss=0.0_seed=0: controller.colour: unknown key" in \
        capsys.readouterr().err
    assert main(["check", str(CONFIGS / "paper-3-line.yaml")]) == 0     # a scenario still is
    assert "ok: paper-3-line: 3 robots" in capsys.readouterr().out


def test_sweep_plots_have_units_start_at_zero_and_say_what_the_bars_are(tmp_path) -> None:
    from orchestrator.experiments.experiment import sweep_figure
    exp = load_experiment(_write(tmp_path, SMALL.replace(
        "metrics: [final_formation_spread, max_dv]",
        "metrics: [final_formation_spread, min_clearance]")))
    rows = [{"loss": loss, "seed": seed, "final_formation_spread": 0.0079 + 0.0001 * seed,
             "min_clearance": -0.03 - 0.001 * seed} for loss in (0.0, 0.5) for seed in (0, 1)]
    fig = sweep_figure(exp, rows, "final_formation_spread")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "loss probability [%]"
    assert ax.get_ylabel() == "final formation spread [mm]"
    assert ax.get_ylim()[0] == 0.0                     # 0.1 mm of spread does not look large
    (line,) = [line for line in ax.get_lines() if line.get_marker() == "o"]   # the means
    assert list(line.get_xdata()) == [0.0, 50.0]
    np.testing.assert_allclose(np.asarray(line.get_ydata(), dtype=float), [7.95, 7.95])
    assert "min-max over 2 seeds" in " ".join(t.get_text() for t in ax.get_legend().get_texts())
    clearance = sweep_figure(exp, rows, "min_clearance").axes[0]
    assert clearance.get_ylabel() == "minimum clearance (distance - sigma) [mm]"
    limits = [line.get_ydata()[0] for line in clearance.get_lines()
              if "checker limit" in line.get_label()]
    assert limits == [-50.0]
    assert clearance.get_ylim()[0] < -50.0


def test_the_checkers_verdicts_are_justified_by_the_scenario() -> None:
    """Clearance is held to the same scenario without faults (the 10-agent case dips 0.119 m
    inside a security circle on its own: a zero-noise baseline must pass, and the limit says
    why); a property with nothing to judge says so instead of passing by default."""
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=40", "obstacles=[]"])
    arrays = _arrays(s, 0.0, 0)
    arrays["clearance"] = np.full_like(arrays["clearance"], 1.0)
    arrays["clearance"][100, 1] = -0.12
    by_name = {p.name: p for p in check(s, [], arrays, fault_free_clearance=-0.119)}
    assert by_name["clearance"].passed is True
    assert by_name["clearance"].limit == pytest.approx(-0.169)
    assert "the run without faults: -0.1190 m" in by_name["clearance"].detail
    deeper = {p.name: p for p in check(s, [], arrays, fault_free_clearance=-0.05)}
    assert deeper["clearance"].passed is False              # 0.07 m deeper than without faults
    clear = {p.name: p for p in check(s, [], arrays, fault_free_clearance=0.4)}
    assert clear["clearance"].limit == pytest.approx(-0.05)   # 0 - tolerance, not 0.35
    assert {p.name: p for p in check(s, [], arrays)}["clearance"].passed is False
    everywhere = {p.name: p for p in check(s, _fault(0.0, None), arrays)}
    jump = everywhere["no_velocity_jump_outside_faults"]
    assert jump.passed is None and jump.detail.startswith("not applicable")


def test_a_zero_noise_baseline_passes_and_a_verdict_that_does_not_apply_says_n_a(
        tmp_path) -> None:
    """The shipped sensor-noise sweep cut to its zero-noise runs (10 agents, 180 s): a fault of
    magnitude 0 is left out, so the run is the fault-free baseline and passes every property
    that applies, the jump check too (the paper's case turns at 6.7 m/s^2 by itself), and
    results.csv says n/a where a property does not apply (nothing to reconverge from)."""
    import csv
    text = (CONFIGS / "experiments" / "sensor-noise.yaml").read_text()
    exp_file = tmp_path / "zero.yaml"
    base = (CONFIGS / "experiments").resolve()
    import re
    text = re.sub(r"sweep: \{noise_std_m: \[[^\]]*\]\}", "sweep: {noise_std_m: [0.0]}", text)
    exp_file.write_text(text.replace("base: ../", f"base: {base}/../")
                        .replace("repetitions: 3", "repetitions: 1"))
    from orchestrator.experiments.experiment import run_experiment
    exp = load_experiment(exp_file)
    run_experiment(exp, tmp_path / "out", workers=1, progress=False)
    with open(tmp_path / "out" / "results.csv", newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert row["check.clearance"] == "True", row
    assert float(row["min_clearance"]) < -0.05 < float(row["min_clearance"]) + 0.1
    assert row["check.no_velocity_jump_outside_faults"] == "True"
    assert row["check.formation_holds"] == "True"
    assert row["check.reconverges"] == "n/a" and row["reconverges_margin"] == ""


def test_the_latency_sweeps_seeds_are_not_one_run_repeated() -> None:
    """Its jitter must move some messages by a step: with a jitter under half a step every
    seed rounded to the same delays and the sweep's repetitions were one run, three times."""
    from engine.runner import simulate
    exp = load_experiment(CONFIGS / "experiments" / "latency-sweep.yaml")
    specs = [spec for spec in expand(exp) if spec.values["latency_ms"] == 50]
    assert len(specs) == exp.repetitions >= 2
    poses = []
    for spec in specs[:2]:
        raw = {**spec.scenario, "duration": 5.0}
        poses.append(simulate(parse_scenario(raw)).arrays()["pose"])
    assert not np.array_equal(poses[0], poses[1])


def test_sweep_plots_use_one_unit_per_quantity_and_explain_bursty_loss() -> None:
    """A length is in mm in every sweep's plot, whatever its values; a bursty-loss sweep over p
    also reads as the stationary loss p / (p + r) on a second axis."""
    from orchestrator.experiments.experiment import sweep_figure
    exp = load_experiment(CONFIGS / "experiments" / "bursty-loss-sweep.yaml")
    ps = dict(exp.sweep)["p"]
    for scale in (0.001, 1.0):       # millimetres or metres of clearance: the same unit
        rows = [{"p": p, "seed": 0, "min_clearance": -scale * (i + 1), "clearance_limit": -0.05}
                for i, p in enumerate(ps)]
        fig = sweep_figure(exp, rows, "min_clearance")
        ax = fig.axes[0]
        assert ax.get_ylabel().endswith("[mm]")
        ys = np.asarray(ax.get_lines()[0].get_ydata(), dtype=float)
        np.testing.assert_allclose(ys, [-1000 * scale * (i + 1) for i in range(len(ps))])
    top = [child for child in ax.get_children() if type(child).__name__ == "SecondaryAxis"]
    assert len(top) == 1 and "stationary loss p / (p + r), r = 0.25" in top[0].get_xlabel()
    # the configured p values are 0, 10, 20, 40 and 60 % stationary loss
    forward = top[0]._functions[0]
    np.testing.assert_allclose(forward(np.array(ps) * 100), [0, 10, 20, 40, 60], atol=0.1)
