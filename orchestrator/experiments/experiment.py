"""Scripted experiments: a base scenario, a timeline of faults, a sweep, repetitions.

    name: loss-sweep
    base: ../paper-4-agents.yaml          # relative to the experiment file
    set: {duration: 60}                   # scenario overrides (key paths, like --set)
    faults:                               # the fault timeline; ${name} takes a sweep value
      - {model: loss, probability: "${loss}", kinds: [state], start: 10, stop: 40}
    process_events:                       # the nemesis (needs on_robot_loss.action: continue)
      - {action: kill, robot: "@random_follower", at: 30}
      - {action: restart, robot: "@random_follower", at: 50}   # the same one
    sweep: {loss: [0.0, 0.2, 0.4]}        # cartesian product of every list
    repetitions: 3                        # seeds 0, 1, 2 of every combination (also the
                                          # range finder's noise, sensing.seed, unless `set`
                                          # gives it: then every repetition shares it)
    magnitude: loss                       # the x axis of the plots
    metrics: [final_formation_spread, min_clearance]
    engine: fleet                         # fleet (lockstep processes, the default) or sim
                                          # (in-process, in parallel: the same runs, faster)
    check: {reconverge_within: 20}        # checker options

Targets: wherever a robot id goes (a process event's `robot`, a fault's `senders` and
`receivers`), a selector may stand instead: `@leader`, `@random_follower`, `@random_robot`,
optionally tagged (`@random_follower:b`) to draw another one. A selector is a pure function of
(experiment name, seed, selector): within a run the same selector is the same robot, and the
seed changes the draw.

`fleet experiment FILE --out DIR` writes, per run, `runs/<label>/` (trajectory.npz, metrics.json,
history.jsonl, check.json, status.json), `results.csv` (one row per run, in the order of the
sweep: the swept values, the seed, the metrics and every checked property), rewritten whole as
each run finishes, so an interrupted sweep keeps every finished run; then `plots/<metric>.png`
(each metric against the magnitude, with units: the mean and the min-max over seeds). With
`resume`, a run whose folder holds a completed run of the same scenario on the same engine is
not run again: its row is read back from the folder, so the table is the one an uninterrupted
sweep writes (but for `run_s`, the wall time of the runs that were made). `only` runs those whose label matches a glob
pattern; the table and plots then hold those runs.
"""

from __future__ import annotations

import copy
import csv
import difflib
import fnmatch
import hashlib
import itertools
import json
import re
import os
import time
from collections.abc import Callable, Sequence
import shutil
import tempfile
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from orchestrator.experiments.baseline import Baseline, baseline_key, fault_free_baseline
from orchestrator.experiments.boundary_spec import BoundarySpec, parse_boundary
from orchestrator.experiments.checker import PROPERTY_NAMES, CheckOptions, as_dicts, check
from orchestrator.run.history import HISTORY_FILE, HistoryLog, in_process_history, read_history
from engine.metrics import compute_metrics
from orchestrator.run.nemesis import as_lines, in_process_ops
from protocol.scenario.errors import ScenarioError, shown
from protocol.scenario.parse import parse_scenario
from protocol.scenario.serialise import scenario_to_dict
from protocol.scenario.spec import Scenario
from protocol.atomic_files import write_csv, write_text
from protocol.scenario.loading import apply_override, load_scenario, read_yaml, yaml_problem

DEFAULT_METRICS = ("final_formation_spread", "leader_tracking_error_final", "min_clearance",
                   "collisions", "max_dv", "velocity_jumps")


@dataclass(frozen=True)
class Experiment:
    name: str
    base: Path
    overrides: tuple[tuple[str, Any], ...]
    faults: tuple[dict, ...]
    process_events: tuple[dict, ...]
    sweep: tuple[tuple[str, tuple[Any, ...]], ...]
    repetitions: int
    magnitude: str | None
    metrics: tuple[str, ...]
    engine: str
    check: CheckOptions = field(default_factory=CheckOptions)
    properties: tuple[str, ...] | None = None
    """The checker's properties to judge, in its order (None: all that apply)."""
    map_axes: tuple[str, str] | None = None
    """Two swept keys (x, y) to map the failure rates over (`map:`; summary.py)."""
    boundary: BoundarySpec | None = None
    """A tolerance map to bisect instead of the grid (`boundary:`; boundary.py)."""


@dataclass(frozen=True)
class RunSpec:
    label: str
    values: dict[str, Any]
    seed: int
    scenario: dict[str, Any]


def is_experiment(data: Any) -> bool:
    """Whether a YAML document is an experiment rather than a scenario: an experiment starts
    from a `base` scenario and has no robots of its own."""
    return isinstance(data, dict) and "base" in data and "robots" not in data


EXPERIMENT_FILE_MAX_BYTES = 1024 * 1024
"""A file larger than this is taken for a scenario without reading it as an experiment
(experiment files are a few lines; a large fleet's scenario can be megabytes)."""


def is_experiment_file(path: str | Path) -> bool:
    """Whether the file holds an experiment (see `is_experiment`); False for anything that
    cannot be read as one, which the scenario loader then reports."""
    from protocol.scenario.loading import decode_text, parse_yaml, read_input_file
    try:
        if Path(path).stat().st_size > EXPERIMENT_FILE_MAX_BYTES:
            return False
        raw = read_input_file(path, str(path), EXPERIMENT_FILE_MAX_BYTES)
        return is_experiment(parse_yaml(decode_text(raw, str(path)), str(path)))
    except (OSError, ScenarioError):
        return False


def _cli_overrides(assignments: Sequence[str], source: str) -> tuple[tuple[str, Any], ...]:
    """`--set key.path=value` assignments as (key path, value) pairs, the value read as YAML
    (as `fleet sim --set` reads it)."""
    pairs = []
    for assignment in assignments:
        if "=" not in assignment:
            raise ScenarioError("", f"--set {shown(assignment)}: expected key.path=value",
                                source)
        path, _, text = assignment.partition("=")
        if not path.strip() or any(not k for k in path.strip().split(".")):
            raise ScenarioError("", f"--set {shown(assignment)}: empty key in the path",
                                source)
        try:
            value = read_yaml(text)
            json.dumps(value)
        except yaml.YAMLError as err:
            raise ScenarioError(path, f"--set value {shown(text)} is not valid YAML "
                                f"({yaml_problem(err)})",
                                source) from None
        except (TypeError, ValueError):
            raise ScenarioError(path, f"--set value {shown(text)}: not a number, string, list or "
                                "mapping", source) from None
        pairs.append((path.strip(), value))
    return tuple(pairs)


def load_experiment(path: str | Path, overrides: Sequence[str] = ()) -> Experiment:
    """Read and validate an experiment file; every expanded run must be a valid scenario (the
    first that is not is a ScenarioError naming `FILE: run LABEL`). `overrides` are
    `key.path=value` assignments applied to the base scenario of every run, after the file's
    own `set`. A `boundary:` section adds its swept values and its magnitude's [lo, hi] to the
    sweep (orchestrator/experiments/boundary.py bisects between them)."""
    from protocol.scenario.loading import decode_text, parse_yaml, read_input_file
    source = str(path)
    data = parse_yaml(decode_text(read_input_file(path, source, EXPERIMENT_FILE_MAX_BYTES),
                                  source), source)
    if not isinstance(data, dict):
        raise ScenarioError("", "the top level must be a mapping", source)
    known = {"name", "base", "set", "faults", "process_events", "sweep", "repetitions",
             "magnitude", "metrics", "engine", "check", "properties", "map",
             "search",       # search: the fault search's own section (fleet search reads it)
             "boundary"}     # boundary: a tolerance map's (orchestrator/experiments/boundary.py)
    for key in data:
        if key not in known:
            raise ScenarioError(str(key), f"unknown key (known: {', '.join(sorted(known))})",
                                source)
    if "base" not in data:
        raise ScenarioError("base", "missing required key (the scenario file to start from)",
                            source)
    base = (Path(path).parent / data["base"]).resolve()
    sweep = data.get("sweep") or {}
    if not isinstance(sweep, dict) or not all(isinstance(v, list) and v for v in sweep.values()):
        raise ScenarioError("sweep", "expected a mapping of name -> non-empty list", source)
    boundary = None
    if "boundary" in data:
        boundary = parse_boundary(data["boundary"], sweep, data.get("repetitions", 1),
                                  [data.get(k) for k in ("faults", "process_events", "set")],
                                  source)
        sweep = {**sweep, **boundary.sweep()}
    repetitions = data.get("repetitions", 1)
    if isinstance(repetitions, bool) or not isinstance(repetitions, int) or repetitions < 1:
        raise ScenarioError("repetitions", f"must be an integer >= 1, got {repetitions!r}",
                            source)
    magnitude = data.get("magnitude")
    if magnitude is not None and magnitude not in sweep:
        raise ScenarioError("magnitude", f"{magnitude!r} is not a sweep parameter", source)
    engine = data.get("engine", "fleet")
    if engine not in ("sim", "fleet"):
        raise ScenarioError("engine", f"must be sim or fleet, got {engine!r}", source)
    try:
        options = CheckOptions(**(data.get("check") or {}))
    except TypeError as err:
        raise ScenarioError("check", str(err), source) from None
    own_set = data.get("set") or {}
    if not isinstance(own_set, dict):
        raise ScenarioError("set", "expected a mapping of key.path -> value", source)
    faults = data.get("faults") or []
    if not isinstance(faults, list):
        raise ScenarioError("faults", "expected a list of faults", source)
    events = data.get("process_events") or []
    if not isinstance(events, list):
        raise ScenarioError("process_events", "expected a list of process events", source)
    exp = Experiment(str(data.get("name", Path(path).stem)), base,
                     tuple(own_set.items()) + _cli_overrides(overrides, source),
                     tuple(faults), tuple(events),
                     tuple((k, tuple(v)) for k, v in sweep.items()), repetitions, magnitude,
                     _names(data, "metrics", METRIC_NAMES, source) or DEFAULT_METRICS, engine,
                     options, _names(data, "properties", PROPERTY_NAMES, source),
                     _map_axes(data.get("map"), sweep, source), boundary)
    try:
        specs = expand(exp)
    except ScenarioError as err:
        raise ScenarioError(err.key_path, err.reason, source) from None
    for spec in specs:              # every combination must be a valid scenario
        try:
            parse_scenario(spec.scenario, f"{source}: run {spec.label}")
        except ScenarioError as err:
            raise ScenarioError(err.key_path, err.reason, err.source) from None
    return exp


def _map_axes(value: Any, sweep: dict[str, Any], source: str) -> tuple[str, str] | None:
    if value is None:
        return None
    if not (isinstance(value, list) and len(value) == 2 and all(v in sweep for v in value)):
        raise ScenarioError("map", f"expected two sweep keys [x, y], got {value!r} (the sweep "
                            f"has {', '.join(sweep) or 'none'})", source)
    return value[0], value[1]


def _names(data: dict[str, Any], key: str, known: Sequence[str],
             source: str) -> tuple[str, ...] | None:
    """The experiment's list under `key` (metrics, properties), each name a known one; an
    unknown name is an error naming it and the nearest known name (None: no list given)."""
    names = data.get(key)
    if names is None:
        return None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ScenarioError(key, "expected a list of names", source)
    for i, name in enumerate(names):
        if name not in known:
            close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.5)
            hint = f"; did you mean {close[0]}?" if close else ""
            raise ScenarioError(f"{key}[{i}]", f"unknown {key[:-1].replace('ie', 'y')} "
                                f"{name!r}{hint} (known: {', '.join(known)})", source)
    if key == "properties":          # in the checker's order, each once
        return tuple(n for n in known if n in names)
    return tuple(names)


PLACEHOLDER = re.compile(r"\$\{([^}]*)\}")


def _check_placeholders(exp: Experiment) -> None:
    """Every `${name}` in the set, faults and process events names a sweep key; one that does
    not is an error naming it and the closest key (it was left in, unreplaced, as text that
    the scenario's checks then met in a comparison)."""
    names = [k for k, _ in exp.sweep]
    for where, value in (("set", [v for _, v in exp.overrides]), ("faults", exp.faults),
                         ("process_events", exp.process_events)):
        for name in _placeholders(value):
            if name not in names:
                close = difflib.get_close_matches(name, names, n=1)
                hint = f"; did you mean ${{{close[0]}}}?" if close else ""
                raise ScenarioError(where, f"${{{name}}} is not a sweep key (the sweep has "
                                    f"{', '.join(names) or 'none'}){hint}")


def _placeholders(value: Any) -> list[str]:
    """The `${name}`s in the strings `_substitute` replaces them in (values, not keys)."""
    if isinstance(value, str):
        return PLACEHOLDER.findall(value)
    if isinstance(value, (list, tuple)):
        return [name for v in value for name in _placeholders(v)]
    if isinstance(value, dict):
        return [name for v in value.values() for name in _placeholders(v)]
    return []


def _substitute(value: Any, values: dict[str, Any]) -> Any:
    if isinstance(value, str):
        for name, v in values.items():
            if value == f"${{{name}}}":
                return v
            value = value.replace(f"${{{name}}}", str(v))
        return value
    if isinstance(value, list):
        return [_substitute(v, values) for v in value]
    if isinstance(value, dict):
        return {k: _substitute(v, values) for k, v in value.items()}
    return value


SELECTORS = ("leader", "random_follower", "random_robot")


def select_robot(selector: str, robots: list[str], leader: str, experiment: str,
                 seed: int) -> str:
    """The robot a selector (`@random_follower[:tag]`, ...) names in a run: a pure function of
    its arguments (BLAKE2b), so the same selector is the same robot within a run."""
    kind = selector[1:].split(":", 1)[0]
    if kind not in SELECTORS:
        raise ValueError(f"unknown selector {selector!r} (known: "
                         f"{', '.join('@' + k for k in SELECTORS)}, optionally tagged "
                         "'@random_follower:b')")
    if kind == "leader":
        return leader
    pool = [r for r in robots if r != leader] if kind == "random_follower" else list(robots)
    if not pool:
        raise ValueError(f"{selector!r}: there is no such robot")
    digest = hashlib.blake2b(f"{experiment}|{seed}|{selector}".encode(), digest_size=8)
    return pool[int.from_bytes(digest.digest(), "little") % len(pool)]


def _resolve_selectors(raw: dict[str, Any], experiment: str, seed: int, source: str) -> None:
    robots = [r["id"] for r in raw.get("robots", []) if isinstance(r, dict) and "id" in r]
    leader = raw.get("leader", robots[0] if robots else "")

    def resolve(value: Any, path: str) -> Any:
        if not (isinstance(value, str) and value.startswith("@")):
            return value
        try:
            return select_robot(value, robots, leader, experiment, seed)
        except ValueError as err:
            raise ScenarioError(path, str(err), source) from None

    for i, event in enumerate(raw.get("process_events") or []):
        if isinstance(event, dict) and "robot" in event:
            event["robot"] = resolve(event["robot"], f"process_events[{i}].robot")
    for i, fault in enumerate(raw.get("faults") or []):
        for key in ("senders", "receivers"):
            if isinstance(fault, dict) and isinstance(fault.get(key), list):
                fault[key] = [resolve(v, f"faults[{i}].{key}[{j}]")
                              for j, v in enumerate(fault[key])]


def _label(values: dict[str, Any], seed: int) -> str:
    parts = [f"{k}={v}" for k, v in values.items()]
    return "_".join(parts + [f"seed={seed}"]).replace("/", "-").replace(" ", "")


def sets_sensing_seed(exp: Experiment) -> bool:
    """Whether the experiment's `set` fixes the range finder's noise seed (`sensing.seed`);
    otherwise each repetition draws its own noise from its seed."""
    return any(key == "sensing.seed" or (key == "sensing" and isinstance(value, dict)
                                         and "seed" in value) for key, value in exp.overrides)


FAULT_FILTERS = {"model", "kinds", "senders", "receivers", "start", "stop"}
"""A fault entry's keys that are not its magnitudes."""


def inert_fault(fault: Any) -> bool:
    """A fault of the timeline whose every numeric parameter is 0 (`latency_ms: 0, jitter_ms:
    0`, `probability: 0`, `steps: 0`, `noise_std_m: 0`): it changes nothing, and `expand`
    leaves it out of the run, so a sweep's zero row is a true fault-free run (its window would
    otherwise make the checker treat the whole run as faulty: no jump check, nothing to
    reconverge from)."""
    if not isinstance(fault, dict):
        return False
    numbers = [v for k, v in fault.items() if k not in FAULT_FILTERS
               and isinstance(v, (int, float)) and not isinstance(v, bool)]
    others = [k for k, v in fault.items() if k not in FAULT_FILTERS
              and not (isinstance(v, (int, float)) and not isinstance(v, bool))]
    return bool(numbers) and not others and all(v == 0 for v in numbers)


def expand(exp: Experiment) -> list[RunSpec]:
    _check_placeholders(exp)
    base = scenario_to_dict(load_scenario(exp.base))
    names = [k for k, _ in exp.sweep]
    specs = []
    for combo in itertools.product(*[v for _, v in exp.sweep]) if names else [()]:
        values = dict(zip(names, combo))
        for seed in range(exp.repetitions):
            raw = copy.deepcopy(base)
            for key, value in exp.overrides:
                apply_override(raw, f"{key}={json.dumps(_substitute(value, values))}",
                               str(exp.base))
            raw["faults"] = list(raw.get("faults") or []) + [
                f for f in _substitute(list(exp.faults), values) if not inert_fault(f)]
            raw["process_events"] = list(raw.get("process_events") or []) + \
                _substitute(list(exp.process_events), values)
            raw["seed"] = seed
            if not sets_sensing_seed(exp):
                raw.setdefault("sensing", {})["seed"] = seed
            raw["name"] = f"{exp.name}"
            _resolve_selectors(raw, exp.name, seed, str(exp.base))
            specs.append(RunSpec(_label(values, seed), values, seed, raw))
    return specs


def select_runs(specs: list[RunSpec], patterns: Sequence[str], source: str) -> list[RunSpec]:
    """The runs whose label matches one of the glob patterns (every run for none); a
    ScenarioError for a selection of none."""
    if not patterns:
        return list(specs)
    chosen = [s for s in specs if any(fnmatch.fnmatchcase(s.label, p) for p in patterns)]
    if not chosen:
        shown = ", ".join(s.label for s in specs[:6]) + (", ..." if len(specs) > 6 else "")
        raise ScenarioError("", f"--only {' '.join(repr(p) for p in patterns)}: no run's label "
                            f"matches (the runs: {shown})", source)
    return chosen


def fault_free_clearance(s: Scenario) -> float | None:
    """The smallest clearance of `s` without its faults and process events (`fleet sim`, once
    per such scenario in a process): what the checker's clearance is held to. The whole
    baseline record is `fault_free_baseline(s)` (orchestrator/experiments/baseline.py)."""
    return fault_free_baseline(s).min_clearance


def _row(spec: RunSpec, metrics: dict[str, Any], checks: list[dict[str, Any]],
         metric_names: tuple[str, ...], run_s: float | None) -> dict[str, Any]:
    """A run's row of results.csv from what its folder holds (metrics.json, check.json), so a
    row read back from a finished run is the row the run made."""
    return {"label": spec.label, **spec.values, "seed": spec.seed,
            "sensing.seed": (spec.scenario.get("sensing") or {}).get("seed"),
            **{name: metrics.get(name) for name in dict.fromkeys(metric_names + DEFAULT_METRICS)},
            **{f"check.{c['name']}": "n/a" if c["passed"] is None else c["passed"]
               for c in checks},
            **{f"{c['name']}_margin": c.get("margin") for c in checks
               if c.get("margin") is not None or c["passed"] is None},
            **{"clearance_limit": c.get("limit") for c in checks
               if c["name"] == "clearance"},
            "run_s": run_s}


def _engine_of(status: dict[str, Any]) -> str:
    engine = str(status.get("engine") or "")
    return "fleet" if engine.startswith("fleet") else engine


def completed_row(spec: RunSpec, run_dir: Path, engine: str, metric_names: tuple[str, ...],
                  run_s: float | None = None) -> dict[str, Any] | None:
    """The row of the run in `run_dir` if it is a completed run of this spec's scenario on this
    engine, else None (it has to be run)."""
    from orchestrator.outputs.results import read_status
    status = read_status(run_dir)
    if not status or status.get("status") != "completed" or _engine_of(status) != engine:
        return None
    try:
        if load_scenario(run_dir / "scenario.yaml") != parse_scenario(spec.scenario):
            return None
        metrics = json.loads((run_dir / "metrics.json").read_text())
        checks = json.loads((run_dir / "check.json").read_text())
    except (OSError, ValueError):         # ScenarioError is a ValueError
        return None
    return _row(spec, metrics, checks, metric_names, run_s)


Job = tuple[RunSpec, str, str, CheckOptions, tuple[str, ...], bool, "tuple[str, ...] | None",
            "Baseline | None"]
"""One run for a worker: spec, output folder, engine, checker options, metrics, whether to
show a fleet's steps, the properties to judge, the fault-free baseline (None: made there)."""


def _run_spec(args: Job) -> dict[str, Any]:
    spec, out_dir, engine, options, metric_names, show_steps, chosen, baseline = args
    from orchestrator.outputs.results import (RunFolder, estimated_trajectory_bytes, read_trajectory,
                                      write_json, write_run, write_status, write_text)
    s = parse_scenario(spec.scenario, spec.label)
    out = Path(out_dir) / "runs" / spec.label
    started = time.perf_counter()
    done: dict[str, Any] = {}

    def write_checks(folder: Path, history: list[dict[str, Any]],
                     arrays: dict[str, np.ndarray], metrics: dict[str, Any]) -> None:
        """check.json, and the check appended to history.jsonl, into the run's folder before
        it is put in place."""
        properties = check(s, history, arrays, options,
                           baseline=baseline or fault_free_baseline(s), properties=chosen)
        write_json(folder / "check.json", as_dicts(properties))
        log = HistoryLog(folder / HISTORY_FILE)
        log.append({"event": "check", "properties": as_dicts(properties)})
        log.close()
        if log.error is not None:
            raise log.error
        done.update(properties=properties, metrics=metrics)

    if engine == "fleet":
        from orchestrator.run.outcome import FleetResult
        from orchestrator.run.fleet_run import run_fleet

        def outputs(folder: Path, result: FleetResult) -> None:
            # the fleet wrote its history as the run went: the checker reads it from there
            write_checks(folder, read_history(folder / HISTORY_FILE), read_trajectory(folder),
                         result.metrics)
        run_fleet(s, out, show_progress=show_steps, extra_outputs=outputs)
    else:
        from engine.runner import simulate
        folder = RunFolder.open(out, estimated_trajectory_bytes(s))
        trajectory = simulate(s)
        arrays = trajectory.arrays()
        metrics = write_run(folder.work, s, arrays,
                            lambda: compute_metrics(s, arrays, trajectory.wall_s,
                                                    true_clearance=trajectory.true_clearance))
        # the in-process engine is its own nemesis: every scheduled event, at its step
        history = in_process_history(s, as_lines(in_process_ops(s)))
        write_text(folder.work / HISTORY_FILE, "".join(json.dumps(e) + "\n" for e in history))
        write_checks(folder.work, history, arrays, metrics)
        write_status(folder.work, "completed", s.steps, s.steps, engine="sim")
        folder.commit(complete=True)
    # as metrics.json and check.json hold them, like a row read back by `completed_row`
    metrics = json.loads(json.dumps(done["metrics"]))
    checks = json.loads(json.dumps(as_dicts(done["properties"])))
    return _row(spec, metrics, checks, metric_names, round(time.perf_counter() - started, 3))


def _run_spec_anywhere(args: Job, marker: str) -> tuple[dict[str, Any], dict[str, bytes] | None]:
    """`_run_spec` on a worker of an executor: straight into the output folder if the worker
    sees it (the client's `marker` file is there: a shared file system), returning (row,
    None); else into a temporary folder of its machine, returning the row and the run folder's
    files (path relative to it -> bytes) for the client to write."""
    if Path(marker).exists():
        return _run_spec(args), None
    spec = args[0]
    with tempfile.TemporaryDirectory(prefix="fleet-run-") as scratch:
        row = _run_spec((spec, scratch, *args[2:]))
        folder = Path(scratch) / "runs" / spec.label
        files = {str(path.relative_to(folder)): path.read_bytes()
                 for path in sorted(folder.rglob("*")) if path.is_file()}
    return row, files


def _unpack_run(folder: Path, files: dict[str, bytes]) -> None:
    """A shipped run's files as the run folder `folder` (replacing a previous one whole)."""
    incoming = folder.with_name(f".{folder.name}.incoming")
    shutil.rmtree(incoming, ignore_errors=True)
    for name, content in files.items():
        path = incoming / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content)
    if folder.exists():
        shutil.rmtree(folder)
    incoming.rename(folder)


class ExperimentInterrupted(KeyboardInterrupt):
    """The sweep was interrupted; results.csv holds the `done` runs of `total`."""

    def __init__(self, reason: str, done: int, total: int) -> None:
        super().__init__(reason)
        self.done = done
        self.total = total


def run_experiment(exp: Experiment, out: Path, *, workers: int | None = None,
                   engine: str | None = None, progress: bool = True, only: Sequence[str] = (),
                   resume: bool = False, executor: Executor | None = None
                   ) -> list[dict[str, Any]]:
    """Make the experiment's runs (those matching `only`; with `resume`, not those already
    completed in `out`), rewriting results.csv as each finishes, then the plots; the rows, in
    the sweep's order. Progress (runs done, rate, ETA; a fleet run's steps) goes to stderr. An
    interrupt is an ExperimentInterrupted, after the table of the finished runs is written.

    With an `executor` (any concurrent.futures.Executor, e.g. a Dask cluster's
    `Client.get_executor()`), every run is submitted to it instead of a local pool. A worker
    that sees `out` (a marker file this call puts there) writes the run there; one that does
    not runs it in a temporary folder of its machine and sends its files back with its row, so
    the workers need the project installed but no file system shared with this machine. The
    caller owns the executor (it is not shut down here)."""
    engine = engine or exp.engine
    specs = select_runs(expand(exp), only, exp.name)
    out.mkdir(parents=True, exist_ok=True)
    table = out / "results.csv"
    done = _completed_before(exp, specs, out, engine) if resume else {}
    if done:
        write_table([done[i] for i in sorted(done)], table)
    else:
        table.unlink(missing_ok=True)        # a previous sweep's; its runs are being replaced
    todo = [i for i in range(len(specs)) if i not in done]
    if engine == "fleet":
        workers = 1          # a fleet already uses every core
    workers = max(1, min(workers or os.cpu_count() or 1, os.cpu_count() or 1, len(todo) or 1))
    baselines = dict(zip(todo, baselines_of([specs[i] for i in todo])))
    jobs: dict[int, Job] = {
        i: (specs[i], str(out), engine, exp.check, exp.metrics, progress and engine == "fleet",
            exp.properties, baselines[i]) for i in todo}
    from orchestrator.run.progress import ProgressLine
    bar = ProgressLine(len(specs), progress, unit="run", done=len(done))
    if progress and done:
        bar.note(f"  {len(done)} of {len(specs)} runs already completed in {out / 'runs'}")
    if progress and exp.repetitions > 1 and sets_sensing_seed(exp):
        bar.note(f"  note: the experiment sets sensing.seed, so all {exp.repetitions} "
                 "repetitions share the range finder's noise (only faults and selectors change "
                 "with the seed)")

    def finished(i: int, row: dict[str, Any]) -> None:
        done[i] = row
        write_table([done[k] for k in sorted(done)], table)
        failed = [k[6:] for k, v in row.items() if k.startswith("check.") and v is False]
        if failed or bar.tty:        # off a terminal, ok runs are in the progress lines
            bar.note(f"  [{len(done)}/{len(specs)}] {row['label']}: "
                     f"{'ok' if not failed else 'failed ' + ', '.join(failed)}")
        bar.show(len(done))

    try:
        if executor is not None:
            _run_on_executor(executor, jobs, out, specs, finished)
        elif workers == 1:
            for i in todo:
                if engine == "fleet":
                    bar.note(f"  [{len(done) + 1}/{len(specs)}] {specs[i].label}: running")
                finished(i, _run_spec(jobs[i]))
        else:
            _run_in_pool(workers, jobs, finished)
    except KeyboardInterrupt as err:
        raise ExperimentInterrupted(str(err), len(done), len(specs)) from err
    finally:
        bar.end()
    rows = [done[i] for i in sorted(done)]
    plot_results(exp, rows, out / "plots")
    from orchestrator.experiments.summary import summarise, write_maps, write_summary
    summary = summarise(exp, rows)
    write_summary(summary, out / "summary.csv")
    write_maps(exp, summary, out / "plots")
    return rows


def baselines_of(specs: list[RunSpec]) -> list[Baseline]:
    """Each run's fault-free baseline, one `fleet sim` run per distinct scenario without
    faults (the repetitions of a sweep share theirs), made here once for the experiment."""
    made: dict[str, Baseline] = {}
    out = []
    for spec in specs:
        s = parse_scenario(spec.scenario, spec.label)
        key = baseline_key(s)
        if key not in made:
            made[key] = fault_free_baseline(s)
        out.append(made[key])
    return out


def _completed_before(exp: Experiment, specs: list[RunSpec], out: Path,
                      engine: str) -> dict[int, dict[str, Any]]:
    """The rows of the runs already completed in `out` (`--resume`), by index."""
    done = {}
    wall = _previous_run_s(out / "results.csv")
    for i, spec in enumerate(specs):
        row = completed_row(spec, out / "runs" / spec.label, engine, exp.metrics,
                            wall.get(spec.label))
        if row is not None:
            done[i] = row
    return done


def _run_in_pool(workers: int, jobs: dict[int, tuple],
                 finished: Callable[[int, dict[str, Any]], None]) -> None:
    """The runs on `workers` local processes, each row handed to `finished` as it comes."""
    pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"))
    try:
        futures = {pool.submit(_run_spec, job): i for i, job in jobs.items()}
        for future in as_completed(futures):
            finished(futures[future], future.result())
    finally:
        pool.shutdown(cancel_futures=True)


def _run_on_executor(executor: Executor, jobs: dict[int, tuple], out: Path,
                     specs: list[RunSpec], finished: Callable[[int, dict[str, Any]], None]
                     ) -> None:
    """The runs on the caller's executor (a Dask cluster): a worker that sees `out` (the
    marker file) writes there, one that does not sends its files back with its row."""
    jobs = {i: (*job[:5], False, *job[6:]) for i, job in jobs.items()}
    marker = out / f".executor-{os.getpid()}-{time.time_ns()}"
    marker.touch()
    shipped = {executor.submit(_run_spec_anywhere, job, str(marker.resolve())): i
               for i, job in jobs.items()}
    try:
        for future in as_completed(shipped):
            row, files = future.result()
            if files is not None:
                _unpack_run(out / "runs" / specs[shipped[future]].label, files)
            finished(shipped[future], row)
    finally:
        for future in shipped:
            future.cancel()
        marker.unlink(missing_ok=True)


def _previous_run_s(table: Path) -> dict[str, float | None]:
    """`run_s` of every run in an existing results.csv, by label."""
    try:
        with open(table, newline="") as f:
            return {row["label"]: float(row["run_s"]) if row.get("run_s") else None
                    for row in csv.DictReader(f) if row.get("label")}
    except (OSError, ValueError, KeyError, csv.Error):
        return {}


def write_table(rows: list[dict[str, Any]], path: Path) -> None:
    """results.csv, written whole or not at all (a reader never sees half a table)."""
    write_csv(rows, path)


METRIC_LABELS: dict[str, tuple[str, str]] = {
    "final_formation_spread": ("final formation spread", "m"),
    "leader_tracking_error_final": ("final leader tracking error", "m"),
    "leader_tracking_error_max_after_startup": ("largest leader tracking error", "m"),
    "min_clearance": ("minimum clearance (distance - sigma)", "m"),
    "collisions": ("collisions", "per run"),
    "max_dv": ("largest per-step |dv| (applied)", "m/s"),
    "max_dw": ("largest per-step |domega| (applied)", "rad/s"),
    "velocity_jumps": ("velocity jumps", "per run"),
    "max_omega_dt": ("largest |omega| dt (turn in one step)", "rad"),
    "exact_rounds_max": ("most exchange rounds in a step", "rounds"),
}
"""A readable name and the unit of each metric in `metrics.json`."""
METRIC_NAMES: tuple[str, ...] = (*METRIC_LABELS, "steps", "sim_time_s", "wall_s",
                                 "real_time_factor")
"""The numeric metrics of `metrics.json` an experiment's `metrics:` may list."""
SIGNED_METRICS = {"min_clearance"}
"""Metrics that can be negative; the others are plotted from 0."""
MAGNITUDE_LABELS: dict[str, tuple[str, str, float]] = {
    "loss": ("loss probability", "%", 100.0),
    "probability": ("loss probability", "%", 100.0),
    "p": ("bursty loss: good -> bad probability p", "%", 100.0),
    "dt": ("sampling period dt", "ms", 1000.0),
    "k": ("stale velocity: age k", "steps", 1.0),
    "noise_std_m": ("noise on the range readings, std", "m", 1.0),
    "latency_ms": ("latency", "ms", 1.0),
}
"""(name, unit, factor from the swept value to the unit) of known sweep parameters; others take
their unit from their name's suffix (`latency_ms`, `noise_std_m`, `thaw_at` / `heal`: s)."""
PLOT_UNITS = {"m": ("mm", 1000.0), "m/s": ("mm/s", 1000.0)}
"""The unit a metric is plotted in, the same in every sweep's plot (a formation's errors and
clearances are millimetres to decimetres: mm reads them all)."""


def magnitude_label(name: str) -> tuple[str, float]:
    """The x-axis label of a sweep parameter and the factor to apply to its values."""
    if name in MAGNITUDE_LABELS:
        label, unit, factor = MAGNITUDE_LABELS[name]
        return f"{label} [{unit}]", factor
    for suffix, unit in (("_ms", "ms"), ("_m", "m"), ("_s", "s")):
        if name.endswith(suffix):
            return f"{name[:-len(suffix)].replace('_', ' ')} [{unit}]", 1.0
    if name.endswith("_at") or name in ("heal", "thaw", "at"):
        return f"{name.replace('_', ' ')} [s]", 1.0
    return name.replace("_", " "), 1.0


def metric_label(name: str) -> tuple[str, str, float]:
    """The y-axis label of a metric with its unit (one unit per quantity in every plot: mm
    for lengths), the unit and the factor to apply to its values."""
    label, unit = METRIC_LABELS.get(name, (name.replace("_", " "), "as in metrics.json"))
    unit, factor = PLOT_UNITS.get(unit, (unit, 1.0))
    return f"{label} [{unit}]", unit, factor


def stationary_loss_axis(exp: Experiment) -> float | None:
    """A bursty-loss sweep over p: the fault's r, if it is a number (its x values then read as
    the stationary loss p / (p + r), shown on a second axis)."""
    for fault in exp.faults:
        if fault.get("model") == "bursty_loss" and fault.get("p") == f"${{{exp.magnitude}}}":
            r = fault.get("r", 0.5)
            if isinstance(r, (int, float)) and not isinstance(r, bool) and r > 0:
                return float(r)
    return None


def sweep_figure(exp: Experiment, rows: list[dict[str, Any]], metric: str):
    """One metric against the magnitude: the mean over seeds with min-max bars, one line per
    combination of the other sweep parameters. Metrics that cannot be negative start at 0;
    `min_clearance` shows the checker's limit. Returns the matplotlib Figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    assert exp.magnitude is not None
    fig = Figure(figsize=(7.0, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    others = [k for k, _ in exp.sweep if k != exp.magnitude]
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in others), []).append(row)
    order = list(dict((v, None) for _, vs in exp.sweep if _ == exp.magnitude for v in vs))
    numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in order)
    xlabel, x_factor = magnitude_label(exp.magnitude)
    found = [float(r[metric]) for r in rows if r.get(metric) is not None]
    ylabel, y_unit, y_factor = metric_label(metric)
    seeds = exp.repetitions
    spread = f"mean and min-max over {seeds} seeds" if seeds > 1 else "one run per value"
    for key, group in groups.items():
        xs = [x for x in order if any(r[exp.magnitude] == x for r in group)]
        values = [[float(r[metric]) * y_factor for r in group
                   if r[exp.magnitude] == x and r.get(metric) is not None] for x in xs]
        kept = [(x, v) for x, v in zip(xs, values) if v]
        mean = [float(np.mean(v)) for _, v in kept]
        low = [max(0.0, m - min(v)) for m, (_, v) in zip(mean, kept)]   # >= 0 despite rounding
        high = [max(0.0, max(v) - m) for m, (_, v) in zip(mean, kept)]
        name = ", ".join(f"{k}={v}" for k, v in zip(others, key))
        positions = ([float(x) * x_factor for x, _ in kept] if numeric
                     else [order.index(x) for x, _ in kept])
        ax.errorbar(positions, mean, yerr=[low, high] if seeds > 1 else None, marker="o",
                    capsize=3, label=f"{name + ': ' if name else ''}{spread}")
    if not numeric:
        ax.set_xticks(range(len(order)), [str(x) for x in order])
    scaled = [v * y_factor for v in found] or [0.0]
    if metric == "min_clearance":
        limits = [float(r["clearance_limit"]) for r in rows
                  if r.get("clearance_limit") is not None]
        limit = (min(limits) if limits else -exp.check.clearance_tolerance) * y_factor
        ax.axhline(0.0, color="#999999", lw=0.8, ls=":",
                   label="security distance reached (0)")
        ax.axhline(limit, color="#d62828", lw=1.0, ls="--",
                   label=f"checker limit: clearance >= {limit:g} {y_unit}")
        low, high = min(scaled + [limit]), max(scaled + [0.0])
        ax.set_ylim(low - 0.08 * (high - low), high + 0.08 * (high - low))
    elif metric not in SIGNED_METRICS:
        ax.set_ylim(0.0, max(scaled) * 1.1 if max(scaled) > 0 else 1.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    r = stationary_loss_axis(exp) if numeric else None
    if r is not None:
        # p is a per-message switch probability; what it means for the link is p / (p + r)
        top = ax.secondary_xaxis("top", functions=(
            lambda x: 100.0 * (x / x_factor) / np.maximum(x / x_factor + r, 1e-12),
            lambda y: x_factor * (y / 100.0) * r / np.maximum(1.0 - y / 100.0, 1e-12)))
        top.set_xlabel(f"stationary loss p / (p + r), r = {r:g} [%]", fontsize=8)
    ax.set_title(f"{exp.name}: {METRIC_LABELS.get(metric, (metric,))[0]}", fontsize=10,
                 pad=24 if r is not None else None)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.13, right=0.97, bottom=0.13, top=0.8 if r is not None else 0.91)
    return fig


def plot_results(exp: Experiment, rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """`plots/<metric>.png` for each metric against the magnitude (see `sweep_figure`)."""
    if exp.magnitude is None:
        return []
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for metric in exp.metrics:
        path = out / f"{metric}.png"
        sweep_figure(exp, rows, metric).savefig(path, dpi=110, pil_kwargs={"compress_level": 1})
        written.append(path)
    return written
