"""Tolerance maps (orchestrator/experiments/boundary.py): the bisection against synthetic
monotone functions with a known threshold, its two end cases, the rounds over swept values and
seeds without the engine, one tiny real boundary, and bad input."""

from __future__ import annotations

import csv
import re

import numpy as np
import pytest

from conftest import CONFIGS
from orchestrator.experiments.boundary import (Bracket, bisect, breaks_by_rule, load_boundary,
                                               result_from_probes, rounds_needed, run_boundary,
                                               write_boundary)

BOUNDARY = """
name: tiny-boundary
base: {base}
engine: sim
set: {{duration: {duration}}}
faults:
  - {{model: latency, latency_ms: "${{latency_ms}}", jitter_ms: "${{latency_ms}}", kinds: [state]}}
  - {{model: loss, probability: "${{loss}}", kinds: [state]}}
boundary:
  property: {prop}
  magnitude: latency_ms
  range: [{lo}, {hi}]
  tolerance: {tolerance}
  swept: {{loss: {losses}}}
  seeds: {seeds}
"""


def _write(tmp_path, **fields) -> str:
    values = dict(base=CONFIGS / "paper-4-agents.yaml", duration=60, prop="formation_holds",
                  lo=0, hi=640, tolerance=80, losses="[0.0]", seeds=1)
    values.update(fields)
    path = tmp_path / "boundary.yaml"
    path.write_text(BOUNDARY.format(**values))
    return str(path)


@pytest.mark.parametrize("threshold", [0.0 + 1e-9, 13.7, 37.25, 99.9])
@pytest.mark.parametrize("tolerance", [0.5, 3.0])
def test_bisection_brackets_a_known_threshold_to_the_tolerance(threshold, tolerance) -> None:
    asked: list[float] = []

    def breaks(m: float) -> bool:
        asked.append(m)
        return m >= threshold

    b = bisect(breaks, 0.0, 100.0, tolerance)
    assert b.verdict == "found"
    assert b.holds_at is not None and b.breaks_at is not None
    assert b.holds_at < threshold <= b.breaks_at
    assert b.breaks_at - b.holds_at <= tolerance
    assert b.boundary == b.breaks_at
    assert asked[:2] == [0.0, 100.0]
    assert len(asked) == len(b.probes) == rounds_needed(0.0, 100.0, tolerance)
    # every probe's outcome is the function's, and the bracket is the tightest they give
    assert b.holds_at == max(m for m, broke in b.probes if not broke)
    assert b.breaks_at == min(m for m, broke in b.probes if broke)


def test_holds_up_to_hi_and_fails_at_lo() -> None:
    held = bisect(lambda m: m >= 150.0, 0.0, 100.0, 1.0)
    assert (held.verdict, held.holds_at, held.breaks_at, held.boundary) == \
        ("holds up to hi", 100.0, None, None)
    assert len(held.probes) == 2
    failed = bisect(lambda m: True, 5.0, 100.0, 1.0)
    assert (failed.verdict, failed.holds_at, failed.breaks_at, failed.boundary) == \
        ("fails at lo", None, 5.0, 5.0)
    assert len(failed.probes) == 1
    assert Bracket(0, 1, 0.1, verdict="found").probe() is None


def test_rules_over_seeds() -> None:
    margins = [0.2, -0.1, None]
    assert breaks_by_rule(margins, "any")
    assert not breaks_by_rule(margins, "majority")
    assert breaks_by_rule([-1.0, -0.1, 0.3], "majority")
    assert not breaks_by_rule([-1.0, -0.1, 0.3], "all")
    assert breaks_by_rule([-1.0, -0.1, -0.3], "all")
    assert not breaks_by_rule([0.0, None], "any")        # a margin of 0 holds, exactly


def test_rounds_over_swept_values_and_seeds_without_the_engine(tmp_path) -> None:
    """A synthetic margin per run (threshold 300 - 400 loss - 10 seed, in ms): each swept
    value's bracket holds its own threshold, the seeds combine by `any` (the smallest, seed
    2's), and every run is one row of probes.csv."""
    exp, spec = load_boundary(_write(tmp_path, losses="[0.0, 0.25, 0.5, 0.9]", seeds=3,
                                     tolerance=5))

    def evaluate(job):
        raw = job[0]
        latency = next((f["latency_ms"] for f in raw["faults"] if f["model"] == "latency"), 0)
        loss = next((f["probability"] for f in raw["faults"] if f["model"] == "loss"), 0.0)
        return 300.0 - 400.0 * loss - 10.0 * raw["seed"] - latency, 0.0

    result = run_boundary(exp, spec, workers=1, evaluate=evaluate,
                          baseline_of=lambda s: None)
    thresholds = {0.0: 280.0, 0.25: 180.0, 0.5: 80.0, 0.9: None}
    for values, b in result.rows:
        t = thresholds[values["loss"]]
        if t is None:                        # broken at lo already (margin < 0 at 0 ms)
            assert b.verdict == "fails at lo" and b.boundary == 0.0
            continue
        assert b.verdict == "found"
        assert b.holds_at <= t < b.breaks_at and b.breaks_at - b.holds_at <= 5
    assert result.runs == 3 * sum(len(b.probes) for _, b in result.rows)
    out = tmp_path / "out"
    write_boundary(exp, result, out)
    with open(out / "boundary.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["loss"] for r in rows] == ["0.0", "0.25", "0.5", "0.9"]
    assert rows[-1]["verdict"] == "fails at lo"
    assert sum(int(r["runs"]) for r in rows) == result.runs
    with open(out / "probes.csv") as f:
        assert len(list(csv.DictReader(f))) == result.runs
    assert (out / "boundary.png").stat().st_size > 10_000
    again = result_from_probes(spec, out / "probes.csv")     # a map redrawn from its probes
    assert [(v, b.holds_at, b.breaks_at, b.verdict) for v, b in again.rows] == \
        [(v, b.holds_at, b.breaks_at, b.verdict) for v, b in result.rows]


def test_a_tiny_real_boundary(tmp_path) -> None:
    """paper-4-agents for 60 s, loss 0, one seed: formation_holds breaks between 0 and 640 ms
    of latency (jitter = latency); with 3 seeds it breaks at 590 ms (docs/results.md), so one
    seed's boundary, to 80 ms, lies in [400, 640]; and each probe's verdict is its margin's
    sign."""
    exp, spec = load_boundary(_write(tmp_path))
    result = run_boundary(exp, spec, workers=1)
    ((values, b),) = result.rows
    assert b.verdict == "found"
    assert 400.0 <= b.holds_at < b.breaks_at <= 640.0
    assert b.breaks_at - b.holds_at <= 80.0
    margins = {p["latency_ms"]: p["margin"] for p in result.probes}
    assert margins[0] > 0.0 and margins[640] < 0.0
    assert all((p["margin"] < 0) == p["broke"] for p in result.probes)
    assert np.isclose(margins[0], 0.105, atol=0.01)     # the fault-free run: its tolerance


@pytest.mark.parametrize(("fields", "key"), [
    (dict(prop="no_colision"), "boundary.property"),
    (dict(prop="every_process_ended"), "boundary.property"),
    (dict(lo=100, hi=100), "boundary.range"),
    (dict(lo=200, hi=100), "boundary.range"),
    (dict(tolerance=0), "boundary.tolerance"),
    (dict(tolerance=-5), "boundary.tolerance"),
    (dict(seeds=0), "boundary.seeds"),
])
def test_bad_input_exits_2_naming_the_key(tmp_path, capsys, fields, key) -> None:
    from orchestrator.cli import main
    assert main(["experiment", _write(tmp_path, **fields)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and key in err[0], err


@pytest.mark.parametrize(("old", "new", "key"), [
    ("magnitude: latency_ms", "magnitude: latency", "boundary.magnitude"),
    ("swept: {loss:", "swept: {los:", "boundary.swept.los"),
    ("  seeds: 1", "  seeds: 1\n  rules: any", "boundary.rules"),
])
def test_unknown_keys_exit_2_naming_the_key(tmp_path, capsys, old, new, key) -> None:
    from orchestrator.cli import main
    path = _write(tmp_path)
    text = open(path).read()
    assert old in text
    open(path, "w").write(text.replace(old, new))
    assert main(["experiment", path]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(re.escape(key) + r"\b", err[0]), err


def test_the_command_dry_run_and_what_it_refuses(tmp_path, capsys) -> None:
    from orchestrator.cli import main
    path = _write(tmp_path, losses="[0.0, 0.5]", seeds=2)
    assert main(["experiment", path, "--dry-run", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    # 2 values x 2 seeds x (2 + ceil(log2(640 / 80))) probes
    assert "at most 20 runs" in out and "dry run" in out
    assert not (tmp_path / "o").exists()
    assert main(["experiment", path, "--engine", "fleet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--engine" in err[0]
    assert main(["check", path]) == 0                   # fleet check reads the section too
    text = open(path).read()
    open(path, "w").write(text.replace("range: [0, 640]", "range: [640, 0]"))
    assert main(["check", path]) == 2
    assert "boundary.range" in capsys.readouterr().err
