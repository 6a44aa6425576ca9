"""`fleet experiment`: a sweep of runs, here or on a Dask cluster."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from protocol.scenario.errors import ScenarioError


def add_experiment(sub: Any) -> None:
    """`fleet experiment`."""
    experiment = sub.add_parser(
        "experiment", help="run a scripted experiment (fault timeline, sweep, repetitions)",
        description="Run every combination of an experiment's sweep, for every repetition "
        "(seed), as lockstep fleets (engine fleet, the default) or in-process (engine sim, in "
        "parallel, the same runs faster); "
        "write runs/<label>/ (trajectory, metrics, history.jsonl, check.json), results.csv "
        "(rewritten as each run finishes, so an interrupted sweep keeps what finished) and "
        "plots/<metric>.png. Progress (runs done, rate, ETA; a fleet run's steps) goes to "
        "stderr: a bar on a terminal, a few plain lines otherwise. An experiment with a boundary: "
        "section bisects a fault's magnitude per swept value instead (a tolerance map, "
        "in-process: boundary.csv, probes.csv, boundary.png in runs/boundaries/<name>). See "
        "configs/experiments/.")
    experiment.add_argument("file", type=Path, metavar="FILE", help="experiment YAML")
    experiment.add_argument("--set", dest="overrides", action="append", default=[],
                            metavar="KEY=VALUE",
                            help="override a key of the base scenario for every run, after the "
                                 "experiment's own `set`, e.g. --set duration=20 (repeatable; "
                                 "as in fleet sim --set)")
    experiment.add_argument("--only", action="append", default=[], metavar="PATTERN",
                            help="make only the runs whose label matches the glob pattern, e.g. "
                                 "--only 'loss=0.2*' (repeatable: any of them); results.csv and "
                                 "the plots then hold those runs; none matching is an error")
    experiment.add_argument("--resume", action="store_true",
                            help="skip the runs already completed in the output folder (same "
                                 "label, scenario and engine, status completed): an interrupted "
                                 "sweep goes on and ends with the results.csv of an "
                                 "uninterrupted one")
    experiment.add_argument("--dry-run", action="store_true",
                            help="list the runs it would make, by label, and exit; run nothing")
    experiment.add_argument("--out", type=Path, default=None,
                            help="output folder (default: runs/experiments/<name>)")
    experiment.add_argument("--workers", type=int, default=None,
                            help="parallel runs (sim engine; default and maximum: the cores)")
    experiment.add_argument("--engine", choices=("sim", "fleet"), default=None,
                            help="override the experiment's engine")
    experiment.add_argument("--executor", default="local", metavar="local|dask://HOST:PORT",
                            help="where the runs are made: a pool of --workers processes here "
                                 "(local, the default), or a Dask cluster's workers, given "
                                 "its scheduler (needs the cluster extra: pip install "
                                 "'formation-lab[cluster]'); see README, Sweeps on several "
                                 "machines")
    experiment.add_argument("--quiet", action="store_true",
                            help="no progress lines or summary")


def _executor_client(executor: str):
    """None for `local`; for dask://HOST:PORT a connected distributed.Client."""
    if executor == "local":
        return None
    if not executor.startswith("dask://") or not executor[len("dask://"):]:
        raise ScenarioError("--executor", f"{executor!r} is neither local nor dask://HOST:PORT")
    try:
        from distributed import Client
    except ImportError:
        raise ScenarioError("--executor", "a Dask cluster needs the distributed package: pip "
                            "install 'formation-lab[cluster]'") from None
    address = "tcp://" + executor[len("dask://"):]
    try:
        return Client(address, timeout=30)
    except (OSError, TimeoutError) as err:
        raise ScenarioError("--executor", f"no Dask scheduler answers at {address}: "
                            f"{err}") from None


def experiment(args: argparse.Namespace) -> int:
    from orchestrator.experiments.experiment import (ExperimentInterrupted, completed_row, expand,
                                         load_experiment, run_experiment, select_runs)
    from protocol.shell import interrupt_on_signals
    exp = load_experiment(args.file, args.overrides)
    if exp.boundary is not None:
        return boundary(args)
    engine = args.engine or exp.engine
    out = args.out or Path("runs") / "experiments" / exp.name
    specs = select_runs(expand(exp), args.only, str(args.file))
    if args.dry_run:
        print(f"fleet experiment: {exp.name}: {len(specs)} runs ({engine} engine)  ->  {out}  "
              "(dry run: nothing is run)")
        for spec in specs:
            skipped = args.resume and completed_row(spec, out / "runs" / spec.label, engine,
                                                    exp.metrics) is not None
            print(f"  {spec.label}{'  (completed: skipped by --resume)' if skipped else ''}")
        return 0
    if not args.quiet:
        print(f"fleet experiment: {exp.name}: {len(specs)} runs ({engine} engine)  ->  {out}",
              flush=True)
    client = _executor_client(args.executor)
    interrupt_on_signals()
    started = time.monotonic()
    try:
        rows = run_experiment(exp, out, workers=args.workers, engine=args.engine,
                              progress=not args.quiet, only=args.only, resume=args.resume,
                              executor=client.get_executor() if client else None)
    except ExperimentInterrupted as err:
        print(f"fleet experiment: interrupted after {err.done} of {err.total} runs; "
              f"{out / 'results.csv'} holds them; run again with --resume to go on",
              file=sys.stderr)
        return 130
    finally:
        if client is not None:
            client.close()
    failed = sum(any(k.startswith("check.") and v is False for k, v in r.items()) for r in rows)
    if not args.quiet:
        from orchestrator.experiments.summary import summarise, summary_text
        print(f"  {len(rows)} runs in {time.monotonic() - started:.1f} s; {failed} with a failed "
              f"property; results.csv, summary.csv, plots/ in {out}")
        print(summary_text(exp, summarise(exp, rows)))
    return 0


def boundary(args: argparse.Namespace) -> int:
    """An experiment with a `boundary:` section: bisect it (in-process) and write its map."""
    from orchestrator.experiments.boundary import (boundary_text, load_boundary, rounds_needed,
                                                   run_boundary, write_boundary)
    exp, spec = load_boundary(args.file, args.overrides)
    if args.engine == "fleet" or args.executor != "local" or args.only or args.resume:
        raise ScenarioError("--engine" if args.engine == "fleet" else "--executor" if
                            args.executor != "local" else "--only" if args.only else
                            "--resume", "a boundary runs in-process on the local pool only")
    out = args.out or Path("runs") / "boundaries" / exp.name
    values = 1
    for _, v in spec.swept:
        values *= len(v)
    most = values * spec.seeds * rounds_needed(spec.lo, spec.hi, spec.tolerance)
    print(f"fleet experiment: {exp.name}: boundary of {spec.property} in {spec.magnitude} "
          f"over [{spec.lo:g}, {spec.hi:g}] to {spec.tolerance:g}, {values} swept values x "
          f"{spec.seeds} seeds ({spec.rule} breaks it), at most {most} runs  ->  {out}"
          + ("  (dry run: nothing is run)" if args.dry_run else ""), flush=True)
    if args.dry_run:
        return 0
    result = run_boundary(exp, spec, workers=args.workers,
                          progress=None if args.quiet else
                          (lambda line: print(line, file=sys.stderr, flush=True)))
    write_boundary(exp, result, out)
    if not args.quiet:
        print(f"  {result.runs} runs in {result.wall_s:.1f} s; boundary.csv, probes.csv, "
              f"boundary.png in {out}")
        print(boundary_text(result))
    return 0
