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
    repetitions: 3                        # seeds 0, 1, 2 of every combination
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
history.jsonl, check.json), then `results.csv` (one row per run: the swept values, the seed, the
metrics and every checked property) and `plots/<metric>.png` (each metric against the
magnitude, mean and spread over seeds).
"""

from __future__ import annotations

import copy
import csv
import hashlib
import itertools
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from orchestrator.checker import CheckOptions, as_dicts, check
from orchestrator.metrics import compute_metrics
from protocol.scenario import ScenarioError, parse_scenario, scenario_to_dict
from protocol.scenario_file import apply_override, load_scenario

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


@dataclass(frozen=True)
class RunSpec:
    label: str
    values: dict[str, Any]
    seed: int
    scenario: dict[str, Any]


def load_experiment(path: str | Path) -> Experiment:
    source = str(path)
    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as err:
        raise ScenarioError("", f"cannot read the file ({err.strerror})", source) from None
    except yaml.YAMLError as err:
        raise ScenarioError("", f"not valid YAML: {err}", source) from None
    if not isinstance(data, dict):
        raise ScenarioError("", "the top level must be a mapping", source)
    known = {"name", "base", "set", "faults", "process_events", "sweep", "repetitions",
             "magnitude", "metrics", "engine", "check"}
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
    overrides = data.get("set") or {}
    if not isinstance(overrides, dict):
        raise ScenarioError("set", "expected a mapping of key.path -> value", source)
    faults = data.get("faults") or []
    if not isinstance(faults, list):
        raise ScenarioError("faults", "expected a list of faults", source)
    events = data.get("process_events") or []
    if not isinstance(events, list):
        raise ScenarioError("process_events", "expected a list of process events", source)
    exp = Experiment(str(data.get("name", Path(path).stem)), base,
                     tuple(overrides.items()), tuple(faults), tuple(events),
                     tuple((k, tuple(v)) for k, v in sweep.items()), repetitions, magnitude,
                     tuple(data.get("metrics") or DEFAULT_METRICS), engine, options)
    try:
        specs = expand(exp)
    except ScenarioError as err:
        raise ScenarioError(err.key_path, err.reason, source) from None
    for spec in specs:              # every combination must be a valid scenario
        try:
            parse_scenario(spec.scenario, f"{source} [{spec.label}]")
        except ScenarioError as err:
            raise ScenarioError(err.key_path, err.reason, err.source) from None
    return exp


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


def expand(exp: Experiment) -> list[RunSpec]:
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
            raw["faults"] = list(raw.get("faults") or []) + _substitute(list(exp.faults), values)
            raw["process_events"] = list(raw.get("process_events") or []) + \
                _substitute(list(exp.process_events), values)
            raw["seed"] = seed
            raw["name"] = f"{exp.name}"
            _resolve_selectors(raw, exp.name, seed, str(exp.base))
            specs.append(RunSpec(_label(values, seed), values, seed, raw))
    return specs


def _run_spec(args: tuple[RunSpec, str, str, CheckOptions, tuple[str, ...]]) -> dict[str, Any]:
    spec, out_dir, engine, options, metric_names = args
    from orchestrator.results import (RunFolder, estimated_trajectory_bytes, read_trajectory,
                                      write_json, write_run, write_status, write_text)
    s = parse_scenario(spec.scenario, spec.label)
    out = Path(out_dir) / "runs" / spec.label
    started = time.perf_counter()
    history: dict[str, Any] = {"process_events": [
        {"action": e.action, "robot": e.robot, "start": e.at, "stop": None}
        for e in s.process_events], "faults": [
        {"model": f.model, "params": dict(f.params), "kinds": list(f.kinds),
         "senders": list(f.senders), "receivers": list(f.receivers), "start": f.start,
         "stop": None if f.stop == float("inf") else f.stop} for f in s.faults]}
    done: dict[str, Any] = {}

    def write_checks(folder: Path, arrays: dict[str, np.ndarray],
                     metrics: dict[str, Any]) -> None:
        """check.json and history.jsonl, into the run's folder before it is put in place."""
        properties = check(s, history, arrays, options)
        write_json(folder / "check.json", as_dicts(properties))
        write_text(folder / "history.jsonl", _history_jsonl(history, properties))
        done.update(properties=properties, metrics=metrics)

    if engine == "fleet":
        from orchestrator.fleet_run import FleetResult, run_fleet

        def outputs(folder: Path, result: FleetResult) -> None:
            history["links"] = result.stats["links"]
            history["exit_codes"] = result.stats["orchestrator"]["exit_codes"]
            history["killed"] = result.stats["orchestrator"]["killed"]
            history["nemesis"] = result.stats["orchestrator"]["nemesis"]
            history["world_events"] = result.stats["processes"].get("world", {}).get(
                "events", [])
            write_checks(folder, read_trajectory(folder), result.metrics)
        run_fleet(s, out, show_progress=False, extra_outputs=outputs)
    else:
        from orchestrator.reference_runner import simulate
        folder = RunFolder.open(out, estimated_trajectory_bytes(s))
        trajectory = simulate(s)
        arrays = trajectory.arrays()
        metrics = compute_metrics(s, arrays, trajectory.wall_s)
        write_run(folder.work, s, arrays, metrics)
        write_checks(folder.work, arrays, metrics)
        write_status(folder.work, "completed", s.steps, s.steps, engine="sim")
        folder.commit(complete=True)
    properties, metrics = done["properties"], done["metrics"]
    return {"label": spec.label, **spec.values, "seed": spec.seed,
            **{name: metrics.get(name) for name in dict.fromkeys(metric_names + DEFAULT_METRICS)},
            **{f"check.{p.name}": p.passed for p in properties},
            "run_s": round(time.perf_counter() - started, 3)}


def _history_jsonl(history: dict[str, Any], properties: list[Any]) -> str:
    """One JSON object a line: the faults, what the nemesis did (its `action`), what the world
    saw (its `what`), the messages and exit codes, the checked properties."""
    lines = [{"event": "fault", **fault} for fault in history["faults"]]
    for done in history.get("nemesis", []):
        lines.append({"event": "nemesis", "action": done["event"],
                      **{k: v for k, v in done.items() if k != "event"}})
    for seen in history.get("world_events", []):
        lines.append({"event": "world", "what": seen["event"],
                      **{k: v for k, v in seen.items() if k != "event"}})
    if "links" in history:
        lines.append({"event": "messages", "links": history["links"]})
        lines.append({"event": "processes", "exit_codes": history["exit_codes"]})
    lines.append({"event": "check", "properties": as_dicts(properties)})
    return "".join(json.dumps(line) + "\n" for line in lines)


def run_experiment(exp: Experiment, out: Path, *, workers: int | None = None,
                   engine: str | None = None, progress: bool = True) -> list[dict[str, Any]]:
    engine = engine or exp.engine
    specs = expand(exp)
    out.mkdir(parents=True, exist_ok=True)
    if engine == "fleet":
        workers = 1          # a fleet already uses every core
    workers = max(1, min(workers or os.cpu_count() or 1, os.cpu_count() or 1, len(specs)))
    jobs = [(spec, str(out), engine, exp.check, exp.metrics) for spec in specs]
    rows: list[dict[str, Any]] = []
    if workers == 1:
        results = map(_run_spec, jobs)
    else:
        pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"))
        results = pool.map(_run_spec, jobs)
    try:
        for done, row in enumerate(results, start=1):
            rows.append(row)
            if progress:
                failed = [k[6:] for k, v in row.items() if k.startswith("check.") and v is False]
                print(f"  [{done}/{len(specs)}] {row['label']}: "
                      f"{'ok' if not failed else 'failed ' + ', '.join(failed)}",
                      file=sys.stderr, flush=True)
    finally:
        if workers > 1:
            pool.shutdown(cancel_futures=True)
    write_table(rows, out / "results.csv")
    plot_results(exp, rows, out / "plots")
    return rows


def write_table(rows: list[dict[str, Any]], path: Path) -> None:
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)


def plot_results(exp: Experiment, rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """Each metric against the magnitude: mean over seeds, with the min-max spread; one line
    per combination of the other sweep parameters."""
    if exp.magnitude is None:
        return []
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out.mkdir(parents=True, exist_ok=True)
    others = [k for k, _ in exp.sweep if k != exp.magnitude]
    written = []
    for metric in exp.metrics:
        fig, ax = plt.subplots(figsize=(6.5, 4))
        groups: dict[tuple, list[dict]] = {}
        for row in rows:
            groups.setdefault(tuple(row[k] for k in others), []).append(row)
        order = list(dict((v, None) for _, vs in exp.sweep if _ == exp.magnitude for v in vs))
        numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in order)
        for key, group in groups.items():
            xs = [x for x in order if any(r[exp.magnitude] == x for r in group)]
            values = [[float(r[metric]) for r in group if r[exp.magnitude] == x] for x in xs]
            mean = [float(np.mean(v)) for v in values]
            low = [m - min(v) for m, v in zip(mean, values)]
            high = [max(v) - m for m, v in zip(mean, values)]
            name = ", ".join(f"{k}={v}" for k, v in zip(others, key)) or exp.name
            positions = [float(x) for x in xs] if numeric else [order.index(x) for x in xs]
            ax.errorbar(positions, mean, yerr=[low, high], marker="o", capsize=3, label=name)
        if not numeric:
            ax.set_xticks(range(len(order)), [str(x) for x in order])
        ax.set_xlabel(exp.magnitude)
        ax.set_ylabel(metric)
        ax.set_title(f"{exp.name}: {metric} ({exp.repetitions} seeds)")
        ax.grid(alpha=0.3)
        if others:
            ax.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"{metric}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
