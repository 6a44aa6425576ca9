"""Guided (TPE) against uniform random fault search, and the search's overhead.

    python bench/search.py [--experiment configs/search/search-10.yaml] [--seeds 5]
                           [--runs N] [--set duration=60] [--workers 2] [--figure PATH]

1. Runs to a counterexample: for each optimizer and seed, one search phase (no shrinking) of
   the experiment's search, at most `runs` schedules; two searches at a time (each one worker,
   so the count of runs is the optimizer's alone, not the pool's order). Prints each count and
   the median per optimizer (a search that found nothing counts as `runs`, a lower bound).
2. The guided counterexample of the first seed that found one, shrunk: its operations and
   whether it is 1-minimal.
3. Overhead: the schedules of one random search run again through the search's runner (one
   worker, then two) and through the plain engine alone (`simulate`, as `fleet sim` steps
   them, no checker), schedules per second of each.
4. The figure: best robustness against runs, every search, a colour per optimizer.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orchestrator.experiments import search as s  # noqa: E402
from orchestrator.experiments.budget import schedule_from_json  # noqa: E402


def _setup(experiment: str, overrides: tuple[str, ...], **config: Any) -> s.SearchSetup:
    import dataclasses
    setup = s.load_search(experiment, list(overrides))
    setup = dataclasses.replace(setup, config=dataclasses.replace(setup.config, **config))
    return s.with_baseline(setup)


def one_search(experiment: str, overrides: tuple[str, ...], optimizer: str, seed: int,
               runs: int, out: str) -> dict[str, Any]:
    """One search phase; its runs to a counterexample (None: none found), curve and rows."""
    setup = _setup(experiment, overrides, optimizer=optimizer, seed=seed, runs=runs)
    folder = Path(out) / f"{optimizer}-{seed}"
    folder.mkdir(parents=True, exist_ok=True)
    log = s.SearchLog(folder / "search.csv", resume=False)
    with s.Runner(setup, 1) as runner:
        result = s.search(setup, log, runner, progress=False)
    log.close()
    return {"optimizer": optimizer, "seed": seed, "found_at": result.found_at,
            "best": result.best, "wall_s": result.wall_s, "curve": s.best_curve(log.rows),
            "found": None if result.found is None else s.schedule_json(result.found),
            "schedules": [r["schedule"] for r in log.rows]}


def overhead(experiment: str, overrides: tuple[str, ...], schedules: list[str]
             ) -> dict[str, float]:
    """Schedules per second: the search's runner (1 and 2 workers) and the plain engine."""
    from engine.runner import simulate
    from protocol.scenario.parse import parse_scenario
    setup = _setup(experiment, overrides)
    plan = [schedule_from_json(text) for text in schedules]
    rates = {}
    for workers in (1, 2):
        with s.Runner(setup, workers) as runner:
            runner.many(plan[:2 * workers])          # warm every worker (imports, numba cache)
            started = time.perf_counter()
            runner.many(plan)
            rates[f"search_{workers}_worker"] = len(plan) / (time.perf_counter() - started)
    started = time.perf_counter()
    for schedule in plan:
        simulate(parse_scenario(s.scenario_of(setup, schedule))).arrays()
    rates["engine_alone"] = len(plan) / (time.perf_counter() - started)
    return rates


def run(experiment: str = str(ROOT / "configs/search/search-10.yaml"), seeds: int = 5,
        runs: int | None = None, overrides: tuple[str, ...] = (), workers: int = 2,
        figure: str | None = None, overhead_runs: int = 30) -> dict[str, Any]:
    runs = runs or s.load_search(experiment, list(overrides)).config.runs
    with tempfile.TemporaryDirectory(prefix="bench-search-") as out:
        jobs = [(experiment, tuple(overrides), optimizer, seed, runs, out)
                for seed in range(seeds) for optimizer in ("tpe", "random")]
        started = time.perf_counter()
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            done = list(pool.map(one_search, *zip(*jobs)))
        wall = time.perf_counter() - started
    summary: dict[str, Any] = {"runs_cap": runs, "wall_s": round(wall, 1), "searches": [
        {k: v for k, v in d.items() if k not in ("curve", "schedules")} for d in done]}
    for optimizer in ("tpe", "random"):
        counts = [d["found_at"] or runs for d in done if d["optimizer"] == optimizer]
        summary[f"{optimizer}_runs"] = counts
        summary[f"{optimizer}_median"] = statistics.median(counts)
        summary[f"{optimizer}_found"] = sum(d["found_at"] is not None
                                            for d in done if d["optimizer"] == optimizer)
        print(f"{optimizer}: runs to a counterexample {counts} (cap {runs}), median "
              f"{summary[f'{optimizer}_median']}", flush=True)
    summary["shrunk"] = _shrink_first(experiment, overrides, done)
    random_runs = next(d for d in done if d["optimizer"] == "random")["schedules"]
    summary["overhead"] = overhead(experiment, overrides, random_runs[:overhead_runs])
    print(f"overhead (schedules/s): {summary['overhead']}", flush=True)
    if figure:
        curves = {o: [d["curve"] for d in done if d["optimizer"] == o] for o in ("tpe", "random")}
        s.curve_figure(curves, f"{Path(experiment).stem}: best robustness, {seeds} seeds each",
                       Path(figure))
    return summary


def _shrink_first(experiment: str, overrides: tuple[str, ...], done: list[dict[str, Any]]
                  ) -> dict[str, Any] | None:
    found = next((d for d in done if d["optimizer"] == "tpe" and d["found"]), None) or \
        next((d for d in done if d["found"]), None)
    if found is None:
        return None
    setup = _setup(experiment, overrides)
    with s.Runner(setup, 2) as runner:
        minimal, value, is_minimal, shrink_runs = s.shrink(
            schedule_from_json(found["found"]), lambda batch: [v for v, _ in runner.many(batch)],
            setup.config.budget, 2, setup.config.shrink_runs)
    shrunk = {"from": f"{found['optimizer']} seed {found['seed']}",
              "operations": len(schedule_from_json(found["found"])),
              "minimal_operations": len(minimal), "is_minimal": is_minimal,
              "robustness": value, "shrink_runs": shrink_runs,
              "schedule": s.schedule_json(minimal)}
    print(f"shrunk: {shrunk}", flush=True)
    return shrunk


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--experiment", default=str(ROOT / "configs/search/search-10.yaml"))
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--runs", type=int, default=None)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--figure", default=None)
    a = p.parse_args()
    import json
    summary = run(a.experiment, a.seeds, a.runs, tuple(a.overrides), a.workers, a.figure)
    print(json.dumps(summary, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
