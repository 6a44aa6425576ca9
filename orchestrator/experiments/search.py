"""`fleet search`: falsification of a checker property over fault schedules drawn from a budget.

An experiment file with a `search:` section names the property to break, the budget
(`orchestrator.experiments.budget`), the optimizer (`tpe`, optuna's TPESampler, or `random`,
its RandomSampler: the uniform baseline), the number of runs and the optimizer's seed:

    search:
      property: no_collision
      optimizer: tpe
      runs: 200
      seed: 0
      budget: {max_operations: 3, window: [20, 50], models: {latency: [0, 1000]}}

The search asks the optimizer for a point of the budget's encoding (`study.ask`), decodes it to
a schedule, runs the experiment's scenario with it in-process (`engine.runner.simulate`, as
`fleet sim`; `workers` runs at a time in a local process pool) and tells the optimizer the
property's robustness (`study.tell`): signed, in the property's unit, negative when broken. It
stops at the first counterexample (robustness < 0) or after `runs`, then shrinks the
counterexample (`shrink`) to a 1-minimal one. Every schedule tried is a row of search.csv,
appended as it finishes (so an interrupted search keeps them and `resume` goes on from them).
"""

from __future__ import annotations

import copy
import csv
import json
import math
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.experiments import checker
from orchestrator.experiments.baseline import Baseline
from orchestrator.experiments.budget import (Budget, BudgetError, Schedule, as_experiment_entries,
                                             decode, parse_budget, schedule_from_json,
                                             schedule_json, search_space, weaker)
from orchestrator.experiments.checker import CheckOptions
from orchestrator.experiments.experiment import Experiment, expand, load_experiment
from protocol.scenario.errors import ScenarioError
from protocol.scenario.spec import Scenario

OPTIMIZERS = ("tpe", "random")
NOT_APPLICABLE = 1e3
"""What the optimizer is told for a run the property does not apply to (it holds there)."""
SEARCH_KEYS = {"property", "budget", "optimizer", "runs", "seed", "shrink_runs"}


def property_names() -> tuple[str, ...]:
    """The properties with a robustness margin (the others are yes or no: nothing to drive)."""
    return tuple(n for n in checker.PROPERTY_NAMES if n in MARGIN_PROPERTIES)


MARGIN_PROPERTIES = ("no_collision", "clearance", "reconverges",
                     "no_velocity_jump_outside_faults", "formation_holds")


@dataclass(frozen=True)
class SearchConfig:
    property: str
    budget: Budget
    optimizer: str = "tpe"
    runs: int = 200
    seed: int = 0
    shrink_runs: int = 200
    """At most this many runs for shrinking."""


@dataclass(frozen=True)
class SearchSetup:
    """An experiment and its search, ready to run schedules."""

    experiment: Experiment
    config: SearchConfig
    source: str
    base: dict[str, Any]
    """The experiment's one run as a scenario dict (its own faults in), without a schedule."""
    robots: list[str]
    baseline: Baseline | None = None
    """The scenario's run without faults, every property is judged against (`with_baseline`)."""


def load_search(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> SearchSetup:
    """An experiment file with a `search:` section; a ScenarioError naming the key (as
    `search.budget.models.loss`) for anything wrong."""
    import tempfile
    import yaml
    from protocol.scenario.loading import decode_text, parse_yaml, read_input_file
    source = str(path)
    data = parse_yaml(decode_text(read_input_file(path, source, 1 << 20), source), source)
    if not isinstance(data, dict) or "search" not in data:
        raise ScenarioError("search", "missing: an experiment to search needs a search: section "
                            "(property, budget, optimizer, runs, seed)", source)
    rest = {k: v for k, v in data.items() if k != "search"}
    rest.setdefault("name", Path(path).stem)
    if "base" in rest:
        rest["base"] = str((Path(path).parent / str(rest["base"])).resolve())
    with tempfile.TemporaryDirectory(prefix="fleet-search-") as scratch:
        plain = Path(scratch) / Path(path).name
        plain.write_text(yaml.safe_dump(rest, sort_keys=False))
        try:
            exp = load_experiment(plain, overrides)
        except ScenarioError as err:
            raise err.with_source(source) from None
    if exp.sweep or exp.repetitions != 1:
        raise ScenarioError("sweep" if exp.sweep else "repetitions", "a search makes one run per "
                            "schedule: no sweep, one repetition", source)
    base = expand(exp)[0].scenario
    robots = [r["id"] for r in base["robots"]]
    config = parse_search(data["search"], robots, float(base["duration"]), source)
    return SearchSetup(exp, config, source, base, robots)


def parse_search(data: Any, robots: list[str], duration: float, source: str) -> SearchConfig:
    if not isinstance(data, dict):
        raise ScenarioError("search", "expected a mapping (property, budget, optimizer, runs, "
                            "seed)", source)
    for key in data:
        if key not in SEARCH_KEYS:
            raise ScenarioError(f"search.{key}", f"unknown key (known: "
                                f"{', '.join(sorted(SEARCH_KEYS))})", source)
    prop = data.get("property")
    if prop not in property_names():
        raise ScenarioError("search.property", f"unknown property {prop!r} (known: "
                            f"{', '.join(property_names())})", source)
    try:
        budget = parse_budget(data.get("budget"), robots, duration)
    except BudgetError as err:
        raise ScenarioError(f"search.{err.key}", err.reason, source) from None
    optimizer = check_optimizer(data.get("optimizer", "tpe"), source)
    counts = {}
    for key, default, least in (("runs", 200, 1), ("seed", 0, 0), ("shrink_runs", 200, 0)):
        value = data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ScenarioError(f"search.{key}", f"must be an integer >= {least}, got "
                                f"{value!r}", source)
        counts[key] = value
    return SearchConfig(prop, budget, optimizer, counts["runs"], counts["seed"],
                        counts["shrink_runs"])


def check_optimizer(name: Any, source: str, key: str = "search.optimizer") -> str:
    """The optimizer's name, if known and installed; else a ScenarioError naming `key`."""
    if name not in OPTIMIZERS:
        raise ScenarioError(key, f"unknown optimizer {name!r} (known: "
                            f"{', '.join(OPTIMIZERS)})", source)
    try:
        import optuna  # noqa: F401
    except ImportError:
        raise ScenarioError(key, f"{name} needs optuna, which is not installed "
                            "(pip install optuna)", source) from None
    return str(name)


# --- one schedule's run ----------------------------------------------------------------------

def scenario_of(setup: SearchSetup, schedule: Schedule) -> dict[str, Any]:
    """The experiment's run with the schedule's faults and process events after its own (the
    order `fleet experiment` gives the counterexample file's, so the seeds are the same)."""
    raw = copy.deepcopy(setup.base)
    faults, events = as_experiment_entries(schedule, setup.robots)
    raw["faults"] = list(raw.get("faults") or []) + faults
    raw["process_events"] = list(raw.get("process_events") or []) + events
    if events:
        raw["on_robot_loss"] = {**(raw.get("on_robot_loss") or {}), "action": "continue"}
    return raw


def robustness(s: Scenario, history: list[dict[str, Any]], arrays: dict[str, np.ndarray],
               name: str, options: CheckOptions, baseline: Baseline | None) -> float:
    """The property's signed robustness in the run (negative: broken; the checker's margin,
    judged against the fault-free baseline); NOT_APPLICABLE where it does not apply."""
    margin = checker.robustness(name, s, history, arrays, options, baseline)
    return NOT_APPLICABLE if margin is None else float(margin)


def evaluate(job: tuple[dict[str, Any], str, CheckOptions, Baseline | None]
             ) -> tuple[float, float]:
    """(robustness, wall seconds) of one scenario dict run in-process (a pool's task)."""
    from engine.runner import simulate
    from orchestrator.run.history import in_process_history
    from orchestrator.run.nemesis import as_lines, in_process_ops
    from protocol.scenario.parse import parse_scenario
    raw, name, options, baseline = job
    started = time.perf_counter()
    s = parse_scenario(raw, "search")
    arrays = simulate(s).arrays()
    history = in_process_history(s, as_lines(in_process_ops(s)))
    return robustness(s, history, arrays, name, options, baseline), \
        time.perf_counter() - started


# --- the pool ---------------------------------------------------------------------------------

@dataclass
class Runner:
    """Runs schedules of one setup, here (one worker), in a local process pool, or on the
    caller's executor (a Dask cluster's, `workers` at a time: its worker threads)."""

    setup: SearchSetup
    workers: int = 1
    pool: Any = field(default=None, repr=False)
    """A ProcessPoolExecutor of our own, or the caller's executor (not ours to shut down)."""
    external: bool = False

    def __enter__(self) -> "Runner":
        if self.pool is not None:
            self.external = True
        elif self.workers > 1:
            self.pool = ProcessPoolExecutor(self.workers, mp_context=get_context("spawn"))
        return self

    def __exit__(self, *exc: object) -> None:
        if self.pool is not None and not self.external:
            self.pool.shutdown(wait=exc[0] is None, cancel_futures=True)

    def job(self, schedule: Schedule) -> tuple[dict[str, Any], str, CheckOptions,
                                               Baseline | None]:
        s = self.setup
        return scenario_of(s, schedule), s.config.property, s.experiment.check, s.baseline

    def submit(self, schedule: Schedule) -> Future:
        if self.pool is None:
            future: Future = Future()
            try:
                future.set_result(evaluate(self.job(schedule)))
            except Exception as err:        # noqa: BLE001 (handed to the caller, as a pool)
                future.set_exception(err)
            return future
        return self.pool.submit(evaluate, self.job(schedule))

    def many(self, schedules: list[Schedule]) -> list[tuple[float, float]]:
        futures = [self.submit(s) for s in schedules]
        return [f.result() for f in futures]


# --- search.csv -----------------------------------------------------------------------------

COLUMNS = ("run", "phase", "optimizer", "robustness", "best", "operations", "schedule",
           "params", "run_s")


class SearchLog:
    """search.csv, one row per schedule tried, appended and flushed as each finishes."""

    def __init__(self, path: Path, resume: bool) -> None:
        self.path = path
        self.rows = read_log(path) if resume else []
        if not resume:
            path.unlink(missing_ok=True)
        new = not path.exists() or path.stat().st_size == 0
        self._file = open(path, "a", newline="")
        self._writer = csv.DictWriter(self._file, COLUMNS)
        if new:
            self._writer.writeheader()
            self._file.flush()

    def add(self, phase: str, optimizer: str, value: float, schedule: Schedule,
            params: dict[str, Any] | None, run_s: float) -> dict[str, Any]:
        best = min([value] + [float(r["robustness"]) for r in self.rows])
        row = {"run": len(self.rows) + 1, "phase": phase, "optimizer": optimizer,
               "robustness": round(value, 6), "best": round(best, 6),
               "operations": len(schedule), "schedule": schedule_json(schedule),
               "params": json.dumps(params) if params is not None else "",
               "run_s": round(run_s, 3)}
        self._writer.writerow(row)
        self._file.flush()
        self.rows.append(row)
        return row

    def close(self) -> None:
        self._file.close()

    def search_rows(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["phase"] == "search"]


def read_log(path: Path) -> list[dict[str, Any]]:
    try:
        with open(path, newline="") as f:
            return [row for row in csv.DictReader(f) if row.get("robustness")]
    except OSError:
        return []


# --- the search -------------------------------------------------------------------------------

@dataclass
class SearchResult:
    runs: int
    """Schedules the search phase ran (this call and any resumed from search.csv)."""
    best: float
    best_schedule: Schedule
    found: Schedule | None
    """The first counterexample, or None."""
    found_at: int | None = None
    """Its run number (1-based) in the search phase."""
    minimal: Schedule | None = None
    minimal_value: float | None = None
    is_minimal: bool = False
    shrink_runs: int = 0
    wall_s: float = 0.0


def make_study(optimizer: str, seed: int, workers: int) -> Any:
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = (optuna.samplers.RandomSampler(seed=seed) if optimizer == "random" else
               optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=10,
                                          constant_liar=workers > 1))
    return optuna.create_study(direction="minimize", sampler=sampler)


def _replay(study: Any, log: SearchLog, budget: Budget) -> None:
    """The search phase's rows of a resumed search.csv told to the new study."""
    import optuna
    space = search_space(budget)
    for row in log.search_rows():
        if row["params"]:
            study.add_trial(optuna.trial.create_trial(
                params=json.loads(row["params"]), distributions=space,
                value=float(row["robustness"])))


def search(setup: SearchSetup, log: SearchLog, runner: Runner, optimizer: str | None = None,
           progress: bool = True) -> SearchResult:
    """The search phase: ask/tell until a counterexample or `runs` schedules in all."""
    from tqdm import tqdm
    cfg = setup.config
    optimizer = optimizer or cfg.optimizer
    started = time.perf_counter()
    # a resumed study draws on from a seed of its own (the same seed would redraw the points
    # told to it from search.csv)
    study = make_study(optimizer, cfg.seed + len(log.search_rows()), runner.workers)
    _replay(study, log, cfg.budget)
    result = _result_of(log)
    space = search_space(cfg.budget)
    pending: dict[Future, tuple[Any, Schedule]] = {}
    bar = tqdm(total=cfg.runs, initial=result.runs, desc=f"search ({optimizer})", unit="run",
               disable=not progress, dynamic_ncols=True)
    try:
        while pending or (result.found is None and result.runs + len(pending) < cfg.runs):
            while (result.found is None and len(pending) < runner.workers
                   and result.runs + len(pending) < cfg.runs):
                trial = study.ask(space)
                schedule = decode(trial.params, cfg.budget)
                pending[runner.submit(schedule)] = (trial, schedule)
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                trial, schedule = pending.pop(future)
                value, run_s = future.result()
                study.tell(trial, min(value, NOT_APPLICABLE))
                log.add("search", optimizer, value, schedule, trial.params, run_s)
                _count(result, value, schedule)
                bar.update(1)
                bar.set_postfix(best=f"{result.best:.4g}")
    finally:
        bar.close()
        for future in pending:
            future.cancel()
    result.wall_s = time.perf_counter() - started
    return result


def _count(result: SearchResult, value: float, schedule: Schedule) -> None:
    result.runs += 1
    if value < result.best:
        result.best, result.best_schedule = value, schedule
    if value < 0 and result.found is None:
        result.found, result.found_at = schedule, result.runs


def _result_of(log: SearchLog) -> SearchResult:
    result = SearchResult(0, math.inf, (), None)
    for row in log.search_rows():
        _count(result, float(row["robustness"]), schedule_from_json(row["schedule"]))
    return result


# --- shrinking --------------------------------------------------------------------------------

def candidates(schedule: Schedule, budget: Budget) -> Iterator[Schedule]:
    """Every one-step reduction of a schedule: each operation dropped, then each operation
    weakened one step (`budget.weaker`: shorter window, lower magnitude, fewer robots)."""
    for i in range(len(schedule)):
        yield schedule[:i] + schedule[i + 1:]
    for i, op in enumerate(schedule):
        for weak in weaker(op, budget):
            yield schedule[:i] + (weak,) + schedule[i + 1:]


def shrink(schedule: Schedule, values: Callable[[list[Schedule]], list[float]], budget: Budget,
           batch: int = 1, max_runs: int = 200) -> tuple[Schedule, float | None, bool, int]:
    """Shrink a counterexample: take the first one-step reduction (`candidates`, in order,
    `batch` run at a time by `values`) that still breaks the property (robustness < 0), and
    start over from it, until none does: then removing or weakening any one part makes the
    property hold (1-minimal). Returns (schedule, its robustness, whether it is 1-minimal,
    runs); not minimal only if `max_runs` ran out first."""
    current, value, runs = schedule, None, 0
    while True:
        todo = list(candidates(current, budget))
        found = None
        for first in range(0, len(todo), batch):
            if runs >= max_runs:
                return current, value, False, runs
            chunk = todo[first:first + min(batch, max_runs - runs)]
            results = values(chunk)
            runs += len(chunk)
            found = next(((c, v) for c, v in zip(chunk, results) if v < 0), None)
            if found is not None:
                break
        if found is None:
            return current, value, True, runs
        current, value = found


def shrink_found(setup: SearchSetup, log: SearchLog, runner: Runner, result: SearchResult,
                 progress: bool = True) -> None:
    """Shrink the search's counterexample with the runner, each candidate a row of search.csv
    (phase `shrink`); the outcome goes into `result`."""
    from tqdm import tqdm
    assert result.found is not None
    bar = tqdm(desc="shrink", unit="run", disable=not progress, dynamic_ncols=True)

    def values(schedules: list[Schedule]) -> list[float]:
        out = []
        for schedule, (value, run_s) in zip(schedules, runner.many(schedules)):
            log.add("shrink", "shrink", value, schedule, None, run_s)
            out.append(value)
            bar.update(1)
            bar.set_postfix(operations=len(schedule), robustness=f"{value:.4g}")
        return out

    try:
        minimal, value, is_minimal, runs = shrink(
            result.found, values, setup.config.budget, runner.workers,
            setup.config.shrink_runs)
    finally:
        bar.close()
    if value is None:           # nothing smaller broke it: the counterexample's own value
        value = next(float(r["robustness"]) for r in log.search_rows()
                     if r["schedule"] == schedule_json(result.found))
    result.minimal, result.minimal_value = minimal, value
    result.is_minimal, result.shrink_runs = is_minimal, runs


def with_baseline(setup: SearchSetup) -> SearchSetup:
    """The setup with the fault-free baseline its properties are judged against (one run)."""
    from orchestrator.experiments.baseline import fault_free_baseline
    from protocol.scenario.parse import parse_scenario
    return replace(setup, baseline=fault_free_baseline(parse_scenario(setup.base,
                                                                      setup.source)))


# --- outputs ----------------------------------------------------------------------------------

def counterexample_document(setup: SearchSetup, schedule: Schedule, folder: Path
                            ) -> dict[str, Any]:
    """The schedule as an experiment file with one run, to be written in `folder` (its base
    given relative to it): `fleet experiment` makes the very run the search made."""
    import os
    from dataclasses import asdict
    exp = setup.experiment
    faults, events = as_experiment_entries(schedule, setup.robots)
    own = dict(exp.overrides)
    if events:
        own["on_robot_loss.action"] = "continue"
    doc: dict[str, Any] = {
        "name": exp.name,
        "base": os.path.relpath(exp.base, Path(folder).resolve()),
        "engine": "sim",
        "repetitions": 1,
        "set": own,
        "faults": list(exp.faults) + faults,
        "process_events": list(exp.process_events) + events,
        "metrics": list(exp.metrics),
        "properties": (None if exp.properties is None else
                       list(dict.fromkeys([*exp.properties, setup.config.property]))),
        "check": asdict(exp.check),
    }
    return {k: v for k, v in doc.items() if v not in ({}, [], None)}


def write_counterexample(setup: SearchSetup, schedule: Schedule, out: Path,
                         comment: str) -> Path:
    import yaml
    from protocol.atomic_files import write_text
    path = out / "counterexample.yaml"
    text = yaml.safe_dump(counterexample_document(setup, schedule, out), sort_keys=False,
                          default_flow_style=None, width=100)
    write_text(path, "".join(f"# {line}\n" for line in comment.splitlines()) + text)
    return path


def rerun_counterexample(path: Path, out: Path, name: str) -> tuple[Path, bool | None]:
    """Run counterexample.yaml as `fleet experiment` does, into `out`, and give its run
    folder a Rerun recording and the paper-style figures, as `fleet sim` would (what a
    researcher opens first); (the run folder, whether the property failed there: None if the
    checker did not judge it)."""
    from orchestrator.experiments.experiment import run_experiment
    from orchestrator.outputs.results import read_run, write_figures_files, write_recording_file
    exp = load_experiment(path)
    rows = run_experiment(exp, out, workers=1, engine="sim", progress=False)
    verdict = rows[0].get(f"check.{name}")
    folder = out / "runs" / rows[0]["label"]
    s, arrays = read_run(folder)
    write_recording_file(folder / "recording.rrd", s, arrays, f"counterexample-{exp.name}")
    write_figures_files(s, arrays, folder / "figures")
    return folder, (None if verdict == "n/a" else verdict is False)


def best_curve(rows: list[dict[str, Any]]) -> list[float]:
    """The best robustness after each run of the search phase."""
    best, out = math.inf, []
    for row in rows:
        best = min(best, float(row["robustness"]))
        out.append(best)
    return out


def curve_figure(curves: dict[str, list[list[float]]], title: str, path: Path) -> Path:
    """Best robustness against runs: one line per search, a colour per optimizer."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(7.0, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    colours = {"tpe": "#1f77b4", "random": "#ff7f0e"}
    for optimizer, lines in curves.items():
        for k, line in enumerate(lines):
            shown = [min(v, NOT_APPLICABLE) for v in line]
            ax.step(range(1, len(shown) + 1), shown, where="post", alpha=0.8,
                    color=colours.get(optimizer), label=optimizer if k == 0 else None)
    ax.axhline(0.0, color="#d62828", lw=1.0, ls="--", label="broken below 0")
    ax.set_xlabel("runs")
    ax.set_ylabel("best robustness so far [property's unit]")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    return path
