"""Failure rates with intervals over repeated runs, names checked, the research experiment."""

from __future__ import annotations

import csv

import pytest

from conftest import CONFIGS
from orchestrator.experiments.experiment import expand, load_experiment, run_experiment
from orchestrator.experiments.summary import map_figure, summarise, summary_text, wilson


def test_the_wilson_interval_of_known_proportions() -> None:
    low, high = wilson(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    # (k + z^2/2) / (n + z^2) +- z / (n + z^2) sqrt(k (n - k) / n + z^2 / 4), z = 1.95996
    z, k, n = 1.959964, 5, 10
    centre = (k + z * z / 2) / (n + z * z)
    half = z / (n + z * z) * (k * (n - k) / n + z * z / 4) ** 0.5
    assert wilson(k, n) == pytest.approx((centre - half, centre + half), abs=1e-6)


def _exp(tmp_path, extra: str = ""):
    path = tmp_path / "exp.yaml"
    path.write_text(f"name: t\nbase: {CONFIGS / 'paper-3-line.yaml'}\nengine: sim\n"
                    "faults:\n  - {model: loss, probability: \"${loss}\", kinds: [state]}\n"
                    "sweep: {loss: [0.0, 0.5], graph_seed: [1, 2]}\n" + extra)
    return load_experiment(path)


def test_failure_rates_and_collision_probability_per_swept_value(tmp_path) -> None:
    exp = _exp(tmp_path, "map: [loss, graph_seed]\n")
    rows = [{"loss": loss, "graph_seed": 1, "seed": seed,
             "check.no_collision": not (loss and seed < 2), "check.reconverges": "n/a",
             "check.formation_holds": seed == 0 or not loss}
            for loss in (0.0, 0.5) for seed in range(4)]
    summary = summarise(exp, rows)
    assert [(line["loss"], line["runs"]) for line in summary] == [(0.0, 4), (0.5, 4)]
    # the 0.0 rows measured the same thing in every run (only the seed differs): one run
    assert [line["distinct_runs"] for line in summary] == [1, 3]
    clean, lossy = summary
    assert clean["collision_probability"] == 0.0 and clean["no_collision_failed"] == 0
    assert lossy["no_collision_failed"] == 2 and lossy["no_collision_judged"] == 4
    assert lossy["collision_probability"] == 0.5
    assert (lossy["collision_low"], lossy["collision_high"]) == pytest.approx(wilson(2, 4))
    assert lossy["formation_holds_rate"] == 0.75
    assert lossy["reconverges_judged"] == 0 and lossy["reconverges_rate"] is None   # all n/a
    text = summary_text(exp, summary)
    assert "2/4 [0.15, 0.85]" in text and "n/a in every run: reconverges" in text
    assert "never failed" not in text and "2 of 2 rows measured fewer distinct runs" in text
    fig = map_figure(exp, summary, ("loss", "graph_seed"), "collision_probability")
    assert "0.50\n(4)" in [t.get_text() for t in fig.axes[0].texts]


def test_an_unknown_metric_or_property_is_an_error_with_the_nearest_name(tmp_path,
                                                                         capsys) -> None:
    from orchestrator.cli import main
    path = tmp_path / "bad.yaml"
    base = CONFIGS / "paper-3-line.yaml"
    path.write_text(f"name: bad\nbase: {base}\nengine: sim\nmetrics: [formation_spread]\n")
    for command in ("check", "experiment"):
        assert main([command, str(path)]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert "metrics[0]: unknown metric 'formation_spread'; did you mean " \
            "final_formation_spread?" in line, line
    path.write_text(f"name: bad\nbase: {base}\nengine: sim\nproperties: [formation_hold]\n")
    assert main(["check", str(path)]) == 2
    assert "properties[0]: unknown property 'formation_hold'; did you mean formation_holds?" \
        in capsys.readouterr().err


def test_the_research_experiments_zero_row_is_a_true_baseline_and_passes_everything(
        tmp_path) -> None:
    """A fault whose every magnitude is 0 is left out of the run (its window would make the
    checker treat the run as faulty); the full 180 s fault-free run passes every property."""
    exp = load_experiment(CONFIGS / "experiments" / "research-10.yaml")
    specs = expand(exp)
    zero = [s for s in specs if s.values == {"latency_ms": 0, "loss": 0.0, "stale_steps": 0}]
    assert len(zero) == exp.repetitions >= 3 and all(s.scenario["faults"] == [] for s in zero)
    lossy = [s for s in specs if s.values == {"latency_ms": 0, "loss": 0.3, "stale_steps": 0}]
    assert [f["model"] for f in lossy[0].scenario["faults"]] == ["loss"]
    rows = run_experiment(exp, tmp_path / "out", workers=1, progress=False,
                          only=[zero[0].label])
    (row,) = rows
    verdicts = {k: v for k, v in row.items() if k.startswith("check.")}
    assert verdicts["check.no_velocity_jump_outside_faults"] is True
    assert all(v in (True, "n/a") for v in verdicts.values()), verdicts
    with open(tmp_path / "out" / "summary.csv", newline="") as f:
        (line,) = list(csv.DictReader(f))
    assert line["collision_probability"] == "0.0" and line["runs"] == "1"
