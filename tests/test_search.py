"""Fault schedules as data, the budget, the shrinker, and `fleet search` end to end."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, ROOT
from orchestrator.experiments.budget import (ALL, BudgetError, FaultOp, MODELS, decode, encode,
                                             parse_budget, search_space)
from orchestrator.experiments.experiment import expand, load_experiment
from orchestrator.experiments.search import (SearchSetup, counterexample_document, load_search,
                                             scenario_of, shrink)
from protocol.scenario.errors import ScenarioError
from protocol.scenario.parse import parse_scenario

ROBOTS = ["r1", "r2", "r3", "r4"]
BUDGET = {"max_operations": 3, "window": [2, 10], "robots": ["r2", "r3", "r4"],
          "models": {"loss": [0.1, 0.9], "latency": [0, 800], "stale_velocity": [0, 40],
                     "freeze": None, "partition": None, "sensor_noise": [0, 0.2]}}


@pytest.mark.parametrize("change, key, words", [
    ({"models": {"lossy": [0, 1]}}, "budget.models.lossy", "unknown model"),
    ({"models": {"loss": [0, 1.5]}}, "budget.models.loss", "outside loss's range"),
    ({"models": {"latency": [-5, 10]}}, "budget.models.latency", "outside"),
    ({"models": {"loss": [0, 0]}}, "budget.models.loss", "allows nothing"),
    ({"models": {}}, "budget.models", "non-empty"),
    ({"models": {"freeze": [0, 1]}}, "budget.models.freeze", "no magnitude"),
    ({"max_operations": 0}, "budget.max_operations", "allows nothing"),
    ({"window": [8, 3]}, "budget.window", "t_a < t_b"),
    ({"window": [0, 99]}, "budget.window", "duration"),
    ({"robots": []}, "budget.robots", "allows nothing"),
    ({"robots": ["r9"]}, "budget.robots[0]", "not a robot"),
    ({"tries": 3}, "budget.tries", "unknown key"),
    ({"links": [["r2", "r2"]]}, "budget.links[0]", "two different robots"),
    ({"links": [["r2", "r9"]]}, "budget.links[0]", "two different robots"),
    ({"links": "r2>r3"}, "budget.links", "pairs"),
])
def test_budget_errors_name_the_key(change, key, words) -> None:
    with pytest.raises(BudgetError) as err:
        parse_budget({**BUDGET, **change}, ROBOTS, 12.0)
    assert err.value.key == key
    assert words in err.value.reason


def _search_file(tmp_path, search: dict, base: str = "paper-4-agents.yaml",
                 duration: float = 12, name: str = "search.yaml") -> str:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"name": "s", "base": str(CONFIGS / base), "engine": "sim",
                                    "set": {"duration": duration}, "search": search}))
    return str(path)


def test_search_section_errors_exit_2(tmp_path) -> None:
    bad = _search_file(tmp_path, {"property": "no_collision", "budget": {
        **BUDGET, "models": {"loss": [0, 2]}}}, name="bad.yaml")
    with pytest.raises(ScenarioError, match=r"search\.budget\.models\.loss"):
        load_search(bad)
    for search, key in (({"property": "no_colision", "budget": BUDGET}, "search.property"),
                        ({"property": "no_collision", "budget": BUDGET, "optimizer": "cma"},
                         "search.optimizer")):
        with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
            load_search(_search_file(tmp_path, search))
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "search", bad],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "search.budget.models.loss" in done.stderr and len(done.stderr.splitlines()) == 1


def test_encoding_round_trips_to_a_loadable_experiment(tmp_path) -> None:
    setup = load_search(_search_file(tmp_path, {"property": "no_collision", "budget": BUDGET}))
    budget = setup.config.budget
    schedule = (FaultOp("loss", 2.5, 6.0, 0.5, ("r2",)),
                FaultOp("freeze", 3.0, 7.5, None, ("r3",)),
                FaultOp("partition", 4.0, 9.0, None, ("r2", "r3", "r4")))
    params = encode(schedule, budget)
    assert set(params) == set(search_space(budget))
    assert params["s2.target"] == ALL
    back = decode(params, budget)
    assert [op.model for op in back] == ["loss", "freeze", "partition"]
    for a, b in zip(back, schedule):
        assert a.targets == b.targets
        assert a.start == pytest.approx(b.start) and a.stop == pytest.approx(b.stop)
        assert (a.magnitude is None) == (b.magnitude is None)
        if a.magnitude is not None:
            assert a.magnitude == pytest.approx(b.magnitude)
    doc = counterexample_document(setup, back, tmp_path)
    path = tmp_path / "counterexample.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    spec = expand(load_experiment(path))[0]
    assert parse_scenario(spec.scenario) == parse_scenario(scenario_of(setup, back))
    s = parse_scenario(spec.scenario)
    assert [f.model for f in s.faults] == ["loss", "partition"]
    assert [(e.action, e.robot) for e in s.process_events] == [("freeze", "r3"), ("thaw", "r3")]


def test_a_link_target_faults_the_messages_of_one_link_only(tmp_path) -> None:
    """`budget.links`: a network fault on r3 -> r4 alone (senders and receivers), round trip
    through the encoding and a loadable scenario; a model that does not act on links between
    robots (a process fault, a partition, a sensing fault) drawn with a link is left out."""
    setup = load_search(_search_file(tmp_path, {"property": "no_collision", "budget": {
        **BUDGET, "links": [["r3", "r4"]]}}))
    budget = setup.config.budget
    assert "r3>r4" in budget.targets
    schedule = (FaultOp("latency", 2.5, 6.0, 400.0, ("r3>r4",)),)
    back = decode(encode(schedule, budget), budget)
    assert [(op.model, op.targets) for op in back] == [("latency", ("r3>r4",))]
    (fault,) = parse_scenario(scenario_of(setup, back)).faults
    assert (fault.senders, fault.receivers) == (("r3",), ("r4",))
    for model in ("freeze", "partition", "sensor_noise"):
        params = encode(schedule, budget)
        params["s0.model"] = model
        assert decode(params, budget) == (), model


def test_decode_keeps_process_faults_feasible() -> None:
    budget = parse_budget(BUDGET, ROBOTS, 12.0)
    params = encode((FaultOp("freeze", 3.0, 7.0, None, ("r3",)),
                     FaultOp("freeze", 5.0, 9.0, None, ("r3",))), budget)
    assert len(decode(params, budget)) == 1         # the overlapping second freeze is left out
    params["s0.target"] = ALL
    assert len(decode(params, budget)) == 1         # a process fault hits one robot, not '*'


def test_shrinker_finds_the_known_minimum() -> None:
    """robustness = 0.5 - (sum of the loss magnitudes): latency and sensor noise play no
    part, windows and targets neither, so the 1-minimal schedule is loss alone (one or two
    operations whose magnitudes sum above 0.5, each needed), at the shortest window, on one
    robot each."""
    budget = parse_budget({**BUDGET, "min_length": 1.0}, ROBOTS, 12.0)

    def value(schedule) -> float:
        return 0.5 - sum(op.magnitude for op in schedule if op.model == "loss")

    start = (FaultOp("loss", 2.0, 10.0, 0.4, ("r2", "r3", "r4")),
             FaultOp("latency", 2.0, 10.0, 700.0, ("r2", "r3", "r4")),
             FaultOp("loss", 2.0, 10.0, 0.3, ("r2", "r3", "r4")))
    calls = []

    def values(batch):
        calls.append(len(batch))
        return [value(s) for s in batch]

    minimal, v, is_minimal, runs = shrink(start, values, budget, batch=2)
    assert is_minimal and runs == sum(calls) and max(calls) <= 2
    assert v == pytest.approx(value(minimal)) and v < 0
    assert {op.model for op in minimal} == {"loss"}
    assert all(op.stop - op.start == pytest.approx(1.0) for op in minimal)
    assert all(len(op.targets) == 1 for op in minimal)
    # 1-minimal: dropping any operation, or lowering any magnitude one more step, holds
    for i in range(len(minimal)):
        assert value(minimal[:i] + minimal[i + 1:]) >= 0
        lowered = 0.1 + (minimal[i].magnitude - 0.1) / 2
        assert minimal[i].magnitude - 0.1 <= 0.8 / 16 or \
            value(minimal[:i] + (FaultOp("loss", 0, 1, lowered, ("r2",)),)
                  + minimal[i + 1:]) >= 0
    assert minimal == shrink(minimal, values, budget)[0]      # a fixed point
    # a cap on the runs: the result is still a counterexample but not called minimal
    capped = shrink(start, values, budget, max_runs=2)
    assert not capped[2] and capped[3] == 2 and value(capped[0]) < 0


SMALL = {"property": "clearance", "runs": 14, "seed": 0, "budget": {
    "max_operations": 2, "window": [4, 16], "robots": ["r4", "r5", "r6"], "all_robots": False,
    "models": {"latency": [1000, 3000], "freeze": None}}}


@pytest.mark.parametrize("optimizer", ["random", "tpe"])
def test_a_small_search_breaks_and_its_counterexample_reruns(tmp_path, optimizer) -> None:
    path = _search_file(tmp_path, SMALL, "paper-10-agents.yaml", 20)
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "search", path,
                           "--optimizer", optimizer, "--out", str(out), "--quiet"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "clearance broken at run" in done.stdout and "broken again" in done.stdout
    with open(out / "search.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    search_rows = [r for r in rows if r["phase"] == "search"]
    assert float(search_rows[-1]["robustness"]) < 0
    assert all(float(r["robustness"]) >= 0 for r in search_rows[:-1])
    assert (out / "search.png").stat().st_size > 0
    folder = next((out / "counterexample" / "runs").iterdir())  # its run, as fleet sim leaves one
    assert (folder / "recording.rrd").stat().st_size > 0
    assert {p.name for p in (folder / "figures").iterdir()} >= {"trajectories.png",
                                                                 "velocities.png"}
    # the counterexample reruns with fleet experiment and breaks the same property
    again = subprocess.run([sys.executable, "-m", "orchestrator.cli", "experiment",
                            str(out / "counterexample.yaml"), "--out", str(tmp_path / "again"),
                            "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    with open(tmp_path / "again" / "results.csv", newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert row["check.clearance"] == "False"
    assert len(yaml.safe_load((out / "counterexample.yaml").read_text()).get(
        "process_events", [])) % 2 == 0
    if optimizer == "random":       # and on the lockstep fleet of processes, bit for bit
        fleet = subprocess.run([sys.executable, "-m", "orchestrator.cli", "experiment",
                                str(out / "counterexample.yaml"), "--engine", "fleet", "--out",
                                str(tmp_path / "fleet"), "--quiet"], cwd=ROOT,
                               capture_output=True, text=True, timeout=180)
        assert fleet.returncode == 0, fleet.stderr
        with open(tmp_path / "fleet" / "results.csv", newline="") as f:
            (on_fleet,) = list(csv.DictReader(f))
        assert on_fleet["check.clearance"] == "False"
        assert on_fleet["clearance_margin"] == row["clearance_margin"]
        sim = np.load(out / "counterexample" / "runs" / row["label"] / "trajectory.npz")
        lockstep = np.load(tmp_path / "fleet" / "runs" / row["label"] / "trajectory.npz")
        for name in ("pose", "alpha_v", "cmd", "cmd_applied"):
            np.testing.assert_array_equal(sim[name], lockstep[name], err_msg=name)


def test_every_model_makes_a_valid_scenario(tmp_path) -> None:
    setup = load_search(_search_file(tmp_path, {"property": "no_collision", "budget": {
        "max_operations": 1, "window": [1, 5], "models": {m: None for m in MODELS}}}))
    assert isinstance(setup, SearchSetup)
    for name, model in MODELS.items():
        magnitude = None if model.parameter is None else (model.low + model.high) / 4
        parse_scenario(scenario_of(setup, (FaultOp(name, 1.0, 4.0, magnitude, ("r2",)),)))


def test_resume_goes_on_from_search_csv(tmp_path) -> None:
    path = _search_file(tmp_path, SMALL, "paper-10-agents.yaml", 20)
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "orchestrator.cli", "search", path, "--optimizer", "random",
            "--seed", "1",
            "--out", str(out), "--quiet", "--no-shrink"]
    first = subprocess.run(argv + ["--runs", "2"], cwd=ROOT, capture_output=True, text=True,
                           timeout=120)
    assert first.returncode == 0, first.stderr
    with open(out / "search.csv", newline="") as f:
        before = list(csv.DictReader(f))
    # seed 1's first two schedules hold (the engine is deterministic): something to resume
    assert all(float(row["robustness"]) >= 0 for row in before), before
    assert "no counterexample in 2 runs" in first.stdout
    again = subprocess.run(argv + ["--resume"], cwd=ROOT, capture_output=True, text=True,
                           timeout=120)
    assert again.returncode == 0, again.stderr
    with open(out / "search.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows[:2] == before and [int(r["run"]) for r in rows] == list(range(1, len(rows) + 1))
    assert len({r["schedule"] for r in rows}) == len(rows)      # nothing drawn twice
    assert len(rows) <= SMALL["runs"]


def test_an_interrupted_search_keeps_every_run(tmp_path) -> None:
    import os
    import signal
    import time
    path = _search_file(tmp_path, {**SMALL, "runs": 200}, "paper-10-agents.yaml", 20)
    out = tmp_path / "out"
    child = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "search", path,
                              "--optimizer", "random", "--seed", "2", "--out", str(out),
                              "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and child.poll() is None:
            if (out / "search.csv").exists() and \
                    len((out / "search.csv").read_text().splitlines()) >= 4:
                break
            time.sleep(0.1)
        assert child.poll() is None, child.communicate()
        os.killpg(child.pid, signal.SIGINT)
        _, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
    assert child.returncode == 130, err
    assert "interrupted" in err and "--resume" in err
    with open(out / "search.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 3 and all(r["robustness"] for r in rows)
