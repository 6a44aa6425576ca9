"""`fleet search`: drive a property's robustness below zero over a budget of fault schedules."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any


def add_search(sub: Any) -> None:
    """`fleet search`."""
    p = sub.add_parser(
        "search", help="search a budget of fault schedules for one that breaks a property",
        description="Draw fault schedules from the budget of the experiment's search: section, "
        "run each in-process (fleet sim's engine) and drive the property's robustness below 0 "
        "with optuna (TPE, or uniform random as the baseline); stop at a counterexample or "
        "after the runs, shrink it to a 1-minimal schedule and write search.csv (every "
        "schedule tried), counterexample.yaml (an experiment file with one run: fleet "
        "experiment reruns it), counterexample/ (that run, as fleet experiment writes it) and "
        "search.png (best robustness against runs). See docs/faults-and-experiments.md.")
    p.add_argument("file", type=Path, metavar="EXPERIMENT", help="experiment YAML with search:")
    p.add_argument("--optimizer", default=None, help="tpe or random (default: the file's)")
    p.add_argument("--runs", type=int, default=None, help="most schedules to try")
    p.add_argument("--seed", type=int, default=None, help="the optimizer's seed")
    p.add_argument("--workers", type=int, default=1,
                   help="schedules run at a time in a local process pool (default 1)")
    p.add_argument("--executor", default="local", metavar="local|dask://HOST:PORT",
                   help="where the schedules run: a local pool of --workers, or a Dask "
                        "cluster's workers (as fleet experiment's sweeps; every worker needs "
                        "the project installed, 'formation-lab[cluster]')")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: runs/search/<name>)")
    p.add_argument("--resume", action="store_true",
                   help="go on from the search.csv in the output folder")
    p.add_argument("--no-shrink", action="store_true", help="keep the first counterexample")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a key of the base scenario (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _setup(args: argparse.Namespace):
    from orchestrator.experiments.search import check_optimizer, load_search, with_baseline
    from protocol.scenario.errors import ScenarioError
    setup = load_search(args.file, args.overrides)
    changes: dict[str, Any] = {}
    if args.optimizer is not None:
        changes["optimizer"] = check_optimizer(args.optimizer, str(args.file), "--optimizer")
    for key in ("runs", "seed"):
        value = getattr(args, key)
        if value is not None:
            if value < (1 if key == "runs" else 0):
                raise ScenarioError(f"--{key}", f"must be >= {1 if key == 'runs' else 0}, "
                                    f"got {value}")
            changes[key] = value
    if args.no_shrink:
        changes["shrink_runs"] = 0
    if args.workers < 1:
        raise ScenarioError("--workers", f"must be >= 1, got {args.workers}")
    setup = dataclasses.replace(setup, config=dataclasses.replace(setup.config, **changes))
    return with_baseline(setup)


def search(args: argparse.Namespace) -> int:
    from orchestrator.experiments import search as s
    from protocol.shell import interrupt_on_signals
    setup = _setup(args)
    cfg = setup.config
    out = args.out or Path("runs") / "search" / setup.experiment.name
    out.mkdir(parents=True, exist_ok=True)
    if not args.quiet:
        print(f"fleet search: {setup.experiment.name}: break {cfg.property} in at most "
              f"{cfg.runs} runs ({cfg.optimizer}, seed {cfg.seed}, {args.workers} worker"
              f"{'s' if args.workers > 1 else ''})  ->  {out}", flush=True)
    from orchestrator.cli.experiment import _executor_client
    client = _executor_client(args.executor)
    workers = min(args.workers, os.cpu_count() or 1) if client is None else \
        max(1, sum(client.nthreads().values()))
    interrupt_on_signals()
    log = s.SearchLog(out / "search.csv", args.resume)
    started = time.monotonic()
    try:
        with s.Runner(setup, workers, client.get_executor() if client else None) as runner:
            result = s.search(setup, log, runner, progress=not args.quiet)
            if result.found is not None and cfg.shrink_runs > 0:
                s.shrink_found(setup, log, runner, result, progress=not args.quiet)
    except KeyboardInterrupt:
        log.close()
        print(f"fleet search: interrupted; {len(log.rows)} schedules tried are in "
              f"{out / 'search.csv'}; run again with --resume to go on", file=sys.stderr)
        return 130
    log.close()
    s.curve_figure({cfg.optimizer: [s.best_curve(log.search_rows())]},
                   f"{setup.experiment.name}: {cfg.property}", out / "search.png")
    wall = time.monotonic() - started
    if result.found is None:
        print(f"  no counterexample in {result.runs} runs ({wall:.1f} s): the best robustness "
              f"reached is {result.best:.4g} ({len(result.best_schedule)} operations); "
              f"search.csv, search.png in {out}")
        return 0
    return _report(args, setup, result, out, wall)


def _report(args: argparse.Namespace, setup: Any, result: Any, out: Path, wall: float) -> int:
    from orchestrator.experiments import search as s
    from orchestrator.experiments.budget import schedule_json
    cfg = setup.config
    minimal = result.minimal if result.minimal is not None else result.found
    value = result.minimal_value
    shrunk = (f"shrunk in {result.shrink_runs} runs to {len(minimal)} operations"
              f"{' (1-minimal)' if result.is_minimal else ' (shrink stopped at its limit)'}"
              if result.minimal is not None else "not shrunk")
    comment = (f"fleet search {args.file}: {cfg.property} broken at run {result.found_at} "
               f"({cfg.optimizer}, seed {cfg.seed}); {shrunk}"
               + (f"; robustness {value:.6g}" if value is not None else "")
               + f"\nschedule: {schedule_json(minimal)}")
    path = s.write_counterexample(setup, minimal, out, comment)
    folder, broken = s.rerun_counterexample(path, out / "counterexample", cfg.property)
    print(f"  {cfg.property} broken at run {result.found_at} of the search "
          f"({result.runs} runs, {wall:.1f} s in all); {shrunk}:")
    for op in minimal:
        print(f"    {op.model} {op.magnitude if op.magnitude is not None else ''} "
              f"on {','.join(op.targets)} over [{op.start:.3f}, {op.stop:.3f}) s")
    print(f"  {path} rerun with fleet experiment: {cfg.property} "
          f"{'broken again' if broken else 'NOT broken'} ({folder}); search.csv, search.png "
          f"in {out}")
    return 0 if broken is not False else 1
