"""Tolerance maps: for each value of a swept key, the smallest fault magnitude that breaks a
property, bisected to a tolerance over seeds.

An experiment file asks for a boundary instead of a grid with a `boundary:` section:

    boundary:
      property: formation_holds           # a checker property with a robustness margin
      magnitude: latency_ms               # the ${name} of the timeline to bisect
      range: [0, 200]                     # [lo, hi] of the magnitude, in its own unit
      tolerance: 5                        # stop when breaks-at - holds-at <= this
      swept: {loss: [0.0, 0.2, 0.4]}      # the map's other axis (several keys: every combination)
      seeds: 3                            # repetitions of each probe (default: `repetitions`)
      rule: any                           # breaks in any seed (default) | majority | all

`breaks(m)` at one swept value: run the scenario with the magnitude m for every seed
(in-process, `fleet sim`'s engine, `--workers` in parallel) and take the property's signed
margin (checker.robustness, judged against the fault-free baseline); a seed breaks it when the
margin is < 0, and the rule combines the seeds. Why `any` by default: a tolerance is a claim
that the property holds below it, and one seed that breaks it is a counterexample to that
claim; `majority` gives the median-like boundary, `all` the level where it always breaks.

The bisection (`Bracket`, pure) first probes lo and hi: the property breaking at lo is
'fails at lo', holding at hi is 'holds up to hi'; otherwise it halves [holds-at, breaks-at]
until it is no wider than the tolerance. It assumes `breaks` is monotone in m; where it is
not (collisions are not, in the latency: research-10), the boundary found is a magnitude where
it breaks with one below, within the tolerance, where it held: not necessarily the smallest.
The brackets of every swept value advance together, one round of probes at a time, so a round
of S values x R seeds runs in parallel.

Writes `boundary.csv` (one row per swept value: the boundary, the bracket, its verdict, the
runs used), `probes.csv` (every run: swept values, magnitude, seed, margin) and
`boundary.png`, the map.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from orchestrator.experiments.baseline import Baseline, baseline_key, fault_free_baseline
from orchestrator.experiments.boundary_spec import BoundarySpec
from orchestrator.experiments.checker import CheckOptions
from orchestrator.experiments.experiment import Experiment, RunSpec, expand, load_experiment
from protocol.atomic_files import write_csv
from protocol.scenario.errors import ScenarioError
from protocol.scenario.parse import parse_scenario

def breaks_by_rule(margins: Sequence[float | None], rule: str) -> bool:
    """Whether the seeds' margins break the property under the rule (a seed breaks it with a
    margin < 0; a seed where it does not apply, None, holds)."""
    broken = sum(1 for m in margins if m is not None and m < 0.0)
    if rule == "any":
        return broken >= 1
    if rule == "majority":
        return 2 * broken > len(margins)
    return broken == len(margins)


@dataclass
class Bracket:
    """The bisection of one swept value, as a state machine: `probe()` is the next magnitude
    to run (None: done), `tell(m, broke)` its outcome."""

    lo: float
    hi: float
    tolerance: float
    holds_at: float | None = None
    breaks_at: float | None = None
    verdict: str | None = None
    """None while bisecting; then 'found', 'holds up to hi' or 'fails at lo'."""
    probes: list[tuple[float, bool]] = field(default_factory=list)

    def probe(self) -> float | None:
        if self.verdict is not None:
            return None
        if not self.probes:
            return self.lo
        if len(self.probes) == 1:
            return self.hi
        assert self.holds_at is not None and self.breaks_at is not None
        return 0.5 * (self.holds_at + self.breaks_at)

    def tell(self, m: float, broke: bool) -> None:
        self.probes.append((m, broke))
        if len(self.probes) == 1:            # at lo
            if broke:
                self.breaks_at, self.verdict = m, "fails at lo"
            else:
                self.holds_at = m
            return
        if broke:
            self.breaks_at = m
        else:
            self.holds_at = m
        if len(self.probes) == 2 and not broke:
            self.verdict = "holds up to hi"
        elif self.breaks_at is not None and self.holds_at is not None and \
                self.breaks_at - self.holds_at <= self.tolerance:
            self.verdict = "found"

    @property
    def boundary(self) -> float | None:
        """The smallest magnitude found to break it (None: it held up to hi)."""
        return None if self.verdict == "holds up to hi" else self.breaks_at


def bisect(breaks: Callable[[float], bool], lo: float, hi: float,
           tolerance: float) -> Bracket:
    """The bracket of a monotone `breaks` over [lo, hi], to the tolerance (one probe at a
    time; `run_boundary` advances many brackets at once)."""
    bracket = Bracket(lo, hi, tolerance)
    while (m := bracket.probe()) is not None:
        bracket.tell(m, breaks(m))
    return bracket


def rounds_needed(lo: float, hi: float, tolerance: float) -> int:
    """Probes of a bracket that is neither 'fails at lo' nor 'holds up to hi'."""
    return 2 + max(0, math.ceil(math.log2((hi - lo) / tolerance)))


def load_boundary(path: str | Path,
                  overrides: Sequence[str] = ()) -> tuple[Experiment, BoundarySpec]:
    """The experiment and its boundary (load_experiment checks the section and every swept
    value's scenario at lo and at hi)."""
    exp = load_experiment(path, overrides)
    if exp.boundary is None:
        raise ScenarioError("boundary", "missing: this experiment asks for no boundary",
                            str(path))
    return exp, exp.boundary


# --- running it ------------------------------------------------------------------------------

def probe_specs(exp: Experiment, spec: BoundarySpec, values: dict[str, Any],
                m: float) -> list[RunSpec]:
    """The runs of one probe: the swept values and magnitude m, for every seed."""
    one = dataclasses.replace(exp, sweep=tuple((k, (v,)) for k, v in values.items())
                              + ((spec.magnitude, (_tidy(m),)),), repetitions=spec.seeds)
    return expand(one)


def _tidy(m: float) -> float | int:
    """A magnitude as the timeline takes it: a whole number as an int (steps: 4, not 4.0)."""
    return int(m) if float(m).is_integer() else round(m, 9)


Probe = tuple[dict[str, Any], str, CheckOptions, Baseline]


def margin_of(job: Probe) -> tuple[float | None, float]:
    """(the property's margin, wall seconds) of one scenario dict run in-process."""
    from engine.runner import simulate
    from orchestrator.experiments.checker import robustness
    from orchestrator.run.history import in_process_history
    from orchestrator.run.nemesis import as_lines, in_process_ops
    raw, name, options, baseline = job
    started = time.perf_counter()
    s = parse_scenario(raw)
    arrays = simulate(s).arrays()
    history = in_process_history(s, as_lines(in_process_ops(s)))
    margin = robustness(name, s, history, arrays, options, baseline)
    return margin, time.perf_counter() - started


@dataclass
class BoundaryResult:
    spec: BoundarySpec
    rows: list[tuple[dict[str, Any], Bracket]]
    probes: list[dict[str, Any]]
    wall_s: float

    @property
    def runs(self) -> int:
        return len(self.probes)


def run_boundary(exp: Experiment, spec: BoundarySpec, *, workers: int | None = None,
                 progress: Callable[[str], None] | None = None,
                 evaluate: Callable[[Probe], tuple[float | None, float]] = margin_of,
                 baseline_of: Callable[[Any], Baseline] = fault_free_baseline
                 ) -> BoundaryResult:
    """Bisect every swept value's bracket, a round of probes (all values x seeds) at a time,
    on `workers` processes (1: here). `evaluate` runs one probe (default: the engine, then the
    checker's margin), `baseline_of` makes a scenario's fault-free baseline (once per distinct
    one)."""
    import os
    started = time.perf_counter()
    combos = [dict(zip([k for k, _ in spec.swept], c))
              for c in itertools.product(*[v for _, v in spec.swept])]
    brackets = [Bracket(spec.lo, spec.hi, spec.tolerance) for _ in combos]
    baselines: dict[str, Baseline] = {}
    probes: list[dict[str, Any]] = []
    cores = os.cpu_count() or 1
    workers = max(1, min(workers or cores, cores))
    pool = (ProcessPoolExecutor(workers, mp_context=get_context("spawn")) if workers > 1
            else None)
    try:
        round_no = 0
        while True:
            batch = [(i, m, run) for i, b in enumerate(brackets) if (m := b.probe()) is not None
                     for run in probe_specs(exp, spec, combos[i], m)]
            if not batch:
                break
            round_no += 1
            jobs = []
            for _, _, run in batch:
                s = parse_scenario(run.scenario, run.label)
                key = baseline_key(s)
                if key not in baselines:
                    baselines[key] = baseline_of(s)
                jobs.append((run.scenario, spec.property, exp.check, baselines[key]))
            outcomes = list(pool.map(evaluate, jobs) if pool is not None
                            else map(evaluate, jobs))
            by_probe: dict[int, list[float | None]] = {}
            for (i, m, run), (margin, wall) in zip(batch, outcomes):
                by_probe.setdefault(i, []).append(margin)
                probes.append({**combos[i], spec.magnitude: _tidy(m), "seed": run.seed,
                               "margin": margin, "broke": margin is not None and margin < 0,
                               "round": round_no, "run_s": round(wall, 3)})
            for i, margins in by_probe.items():
                m = brackets[i].probe()
                assert m is not None
                brackets[i].tell(m, breaks_by_rule(margins, spec.rule))
            if progress is not None:
                left = sum(b.verdict is None for b in brackets)
                progress(f"  round {round_no}: {len(batch)} runs, {len(probes)} so far, "
                         f"{left} of {len(brackets)} brackets open, "
                         f"{time.perf_counter() - started:.0f} s")
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return BoundaryResult(spec, list(zip(combos, brackets)), probes,
                          time.perf_counter() - started)


# --- outputs ---------------------------------------------------------------------------------

def boundary_rows(result: BoundaryResult) -> list[dict[str, Any]]:
    """boundary.csv's rows: swept values, boundary, bracket [holds_at, breaks_at], verdict,
    probes and runs used."""
    spec = result.spec
    out = []
    for i, (values, b) in enumerate(result.rows):
        runs = sum(1 for p in result.probes if all(p[k] == v for k, v in values.items()))
        out.append({**values, "property": spec.property, "magnitude": spec.magnitude,
                    "boundary": b.boundary, "holds_at": b.holds_at, "breaks_at": b.breaks_at,
                    "verdict": b.verdict, "probes": len(b.probes), "runs": runs,
                    "rule": spec.rule, "seeds": spec.seeds})
    return out


def _csv(rows: list[dict[str, Any]], path: Path) -> None:
    write_csv(rows, path)


def boundary_text(result: BoundaryResult) -> str:
    """The map as a text table (one line per swept value)."""
    spec = result.spec
    keys = [k for k, _ in spec.swept]
    lines = []
    for row in boundary_rows(result):
        where = ", ".join(f"{k}={row[k]}" for k in keys)
        if row["verdict"] == "holds up to hi":
            said = f"holds up to hi ({spec.hi:g})"
        elif row["verdict"] == "fails at lo":
            said = f"fails at lo ({spec.lo:g})"
        else:
            said = (f"breaks at {row['breaks_at']:g} (holds at {row['holds_at']:g}, "
                    f"breaks at {row['breaks_at']:g})")
        lines.append(f"  {where}: {spec.magnitude} {said}; {row['runs']} runs")
    return "\n".join(lines)


def result_from_probes(spec: BoundarySpec, path: Path) -> BoundaryResult:
    """The result a run wrote, rebuilt from its probes.csv (each bracket replayed from its
    probes, round by round): to redraw a map without running it again."""
    with open(path, newline="") as f:
        probes = list(csv.DictReader(f))
    keys = [k for k, _ in spec.swept]
    combos = [dict(zip(keys, c)) for c in itertools.product(*[v for _, v in spec.swept])]
    rows = []
    for values in combos:
        mine = [p for p in probes if all(p[k] == str(v) for k, v in values.items())]
        bracket = Bracket(spec.lo, spec.hi, spec.tolerance)
        for round_no in sorted({int(p["round"]) for p in mine}):
            m = bracket.probe()
            assert m is not None, f"{path}: more probes than the bisection makes"
            margins = [float(p["margin"]) if p["margin"] else None for p in mine
                       if int(p["round"]) == round_no]
            bracket.tell(m, breaks_by_rule(margins, spec.rule))
        rows.append((values, bracket))
    return BoundaryResult(spec, rows, probes, 0.0)


def write_boundary(exp: Experiment, result: BoundaryResult, out: Path) -> list[Path]:
    """boundary.csv, probes.csv and boundary.png in `out`."""
    out.mkdir(parents=True, exist_ok=True)
    _csv(boundary_rows(result), out / "boundary.csv")
    _csv(result.probes, out / "probes.csv")
    from orchestrator.experiments.boundary_figure import boundary_figure
    boundary_figure(exp.name, result).savefig(out / "boundary.png", dpi=150)
    return [out / "boundary.csv", out / "probes.csv", out / "boundary.png"]
