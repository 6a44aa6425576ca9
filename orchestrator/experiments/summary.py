"""What repeated runs say: each property's failure rate with a confidence interval, per swept
value, and the collision probability (pure, from the rows of results.csv).

`summarise(exp, rows)` groups the runs by their swept values (one group per combination, over
the repetitions' seeds) and gives, per property judged in the group, `<property>_failed` (runs
that failed it), `<property>_judged` (runs it applied to: n/a runs are not counted),
`distinct_runs` (how many of the runs differ in what they measured: a row whose faults draw
nothing random is one run repeated), `<property>_rate` (failed / judged) and `<property>_low`, `<property>_high`: the Wilson score
interval of that rate at `CONFIDENCE` (scipy.stats.binomtest(k, n).proportion_ci(method=
"wilson")); and `collision_probability`, `collision_low`, `collision_high`: the same for
`no_collision`, the chance that a run of that value has a contact. Wilson rather than the
normal approximation: 0 failures in n runs gives [0, 0.278] for n = 10, not [0, 0], and it
stays inside [0, 1]. The runs of a group must differ (their seeds draw the faults): identical
runs are one observation, and an interval over them claims more than was measured.

`summary.csv` holds one row per combination; `summary_text` is the table `fleet experiment`
prints.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from protocol.atomic_files import write_csv


class Experiment(Protocol):
    """What a summary reads of an experiment (orchestrator/experiments/experiment.py)."""

    name: str
    sweep: tuple[tuple[str, tuple[Any, ...]], ...]
    map_axes: tuple[str, str] | None

CONFIDENCE = 0.95
"""The confidence level of the intervals."""


def wilson(failed: int, runs: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The Wilson score interval of a proportion failed / runs (runs >= 1)."""
    from scipy.stats import binomtest
    ci = binomtest(failed, runs).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def _properties(rows: list[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(k[6:] for row in rows for k in row if k.startswith("check.")))


OUTCOME_IGNORED = {"label", "seed", "sensing.seed", "run_s"}
"""Columns of results.csv that differ between repetitions whatever the runs did."""


def distinct_runs(group: list[dict[str, Any]]) -> int:
    """How many of the runs differ in what they measured (metrics, verdicts, margins): runs
    whose faults draw nothing random are one run repeated, and count once."""
    return len({tuple(sorted((k, repr(v)) for k, v in row.items() if k not in OUTCOME_IGNORED))
                for row in group})


def summarise(exp: Experiment, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per combination of swept values, in the sweep's order (see the module)."""
    keys = [k for k, _ in exp.sweep]
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row.get(k) for k in keys), []).append(row)
    out = []
    for values, group in groups.items():
        line: dict[str, Any] = {**dict(zip(keys, values)), "runs": len(group),
                                "distinct_runs": distinct_runs(group)}
        for name in _properties(group):
            verdicts = [r.get(f"check.{name}") for r in group]
            judged = [v for v in verdicts if isinstance(v, bool)]
            failed = sum(1 for v in judged if v is False)
            low, high = wilson(failed, len(judged)) if judged else (None, None)
            line.update({f"{name}_failed": failed, f"{name}_judged": len(judged),
                         f"{name}_rate": failed / len(judged) if judged else None,
                         f"{name}_low": low, f"{name}_high": high})
            if name == "no_collision":
                line.update({"collision_probability": line[f"{name}_rate"],
                             "collision_low": low, "collision_high": high})
        out.append(line)
    return out


def write_summary(summary: list[dict[str, Any]], path: Path) -> None:
    write_csv(summary, path)


def _rate(line: dict[str, Any], name: str) -> str:
    if line.get(f"{name}_judged") in (None, 0):
        return "n/a"
    return (f"{line[f'{name}_failed']}/{line[f'{name}_judged']} "
            f"[{line[f'{name}_low']:.2f}, {line[f'{name}_high']:.2f}]")


def summary_text(exp: Experiment, summary: list[dict[str, Any]]) -> str:
    """The failure rates as a text table: per combination, the runs failed of those judged and
    the interval, for each property that failed somewhere (the others: 'never failed')."""
    keys = [k for k, _ in exp.sweep]
    names = list(dict.fromkeys(k[:-len("_failed")] for line in summary for k in line
                               if k.endswith("_failed")))
    failing = [n for n in names if any(line.get(f"{n}_failed") for line in summary)]
    shown = [n for n in names if n == "no_collision" or n in failing]
    header = [*keys, "runs", *shown]
    table = [header] + [[str(line.get(k)) for k in keys] + [str(line["runs"])]
                        + [_rate(line, n) for n in shown] for line in summary]
    widths = [max(len(r[i]) for r in table) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in table]
    unjudged = [n for n in names if not any(line.get(f"{n}_judged") for line in summary)]
    quiet = [n for n in names if n not in shown and n not in unjudged]
    note = (f"failed / judged [Wilson {CONFIDENCE:.0%} interval]; no_collision's rate is the "
            "collision probability")
    if quiet:
        note += f"; never failed: {', '.join(quiet)}"
    if unjudged:
        note += f"; n/a in every run: {', '.join(unjudged)}"
    repeated = [line for line in summary if line["distinct_runs"] < line["runs"]]
    if repeated:
        note += (f"; {len(repeated)} of {len(summary)} rows measured fewer distinct runs than "
                 "they made (distinct_runs in summary.csv: identical runs are one observation, "
                 "and the interval over them claims too much)")
    return "\n".join(["  " + line for line in lines] + ["  " + note])


def map_figure(exp: Experiment, summary: list[dict[str, Any]], axes: tuple[str, str],
               quantity: str):
    """A map of one summary column (`collision_probability`, `formation_holds_rate`, ...) over
    two swept keys (x, y), one panel per combination of the other swept keys; each cell is
    written with its rate and the runs it is over. Returns the matplotlib Figure."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    x_key, y_key = axes
    sweep = dict(exp.sweep)
    others = [k for k, _ in exp.sweep if k not in axes]
    panels: dict[tuple, list[dict[str, Any]]] = {}
    for line in summary:
        panels.setdefault(tuple(line[k] for k in others), []).append(line)
    fig = Figure(figsize=(4.2 * len(panels) + 1.0, 3.8), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.subplots(1, len(panels), squeeze=False)[0]
    xs, ys = list(sweep[x_key]), list(sweep[y_key])
    image = None
    for ax, (key, lines) in zip(grid, panels.items()):
        cells = np.full((len(ys), len(xs)), np.nan)
        for line in lines:
            value = line.get(quantity)
            if value is not None:
                cells[ys.index(line[y_key]), xs.index(line[x_key])] = value
                ax.text(xs.index(line[x_key]), ys.index(line[y_key]),
                        f"{value:.2f}\n({line['runs']})", ha="center", va="center",
                        fontsize=7, color="white" if value > 0.5 else "black")
        image = ax.imshow(cells, origin="lower", vmin=0.0, vmax=1.0, cmap="Reds",
                          aspect="auto")
        ax.set_xticks(range(len(xs)), [str(v) for v in xs])
        ax.set_yticks(range(len(ys)), [str(v) for v in ys])
        ax.set_xlabel(x_key)
        ax.set_ylabel(y_key)
        ax.set_title(", ".join(f"{k}={v}" for k, v in zip(others, key)) or exp.name,
                     fontsize=9)
    name = (quantity.replace("_", " ") if not quantity.endswith("_rate")
            else f"{quantity[:-len('_rate')]}: failure rate")
    if image is not None:
        fig.colorbar(image, ax=list(grid), label=f"{name} (runs per cell)")
    fig.suptitle(f"{exp.name}: {name}", fontsize=10)
    return fig


def write_maps(exp: Experiment, summary: list[dict[str, Any]], out: Path) -> list[Path]:
    """plots/map_<quantity>.png for the collision probability and each property's failure
    rate that is not zero everywhere, over the experiment's `map` keys (none without one)."""
    if exp.map_axes is None:
        return []
    out.mkdir(parents=True, exist_ok=True)
    quantities = ["collision_probability"] + [
        k for k in dict.fromkeys(k for line in summary for k in line)
        if k.endswith("_rate") and k != "no_collision_rate"
        and any(line.get(k) for line in summary)]
    written = []
    for quantity in quantities:
        path = out / f"map_{quantity}.png"
        map_figure(exp, summary, exp.map_axes, quantity).savefig(path, dpi=110)
        written.append(path)
    return written
