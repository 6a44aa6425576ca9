"""The tolerance map as a figure: the swept value on x, the boundary magnitude on y, the
bracket [holds-at, breaks-at] as error bars and the region above it shaded 'breaks'."""

from __future__ import annotations

from typing import Any

from orchestrator.experiments.experiment import magnitude_label


def _x(values: list[Any]) -> tuple[list[float], list[str] | None]:
    """Numeric swept values as they are; others at 0, 1, ... with their names as ticks."""
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values], None
    return [float(i) for i in range(len(values))], [str(v) for v in values]


def boundary_figure(name: str, result: Any):
    """The map of a `boundary.BoundaryResult` (not imported: boundary.py imports this): one
    line per combination of the swept keys after the first; returns the Figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    spec = result.spec
    keys = [k for k, _ in spec.swept]
    x_key = keys[0]
    x_label, x_factor = magnitude_label(x_key)
    y_label, y_factor = magnitude_label(spec.magnitude)
    fig = Figure(figsize=(6.4, 4.2), dpi=150)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    groups: dict[tuple, list[tuple[dict[str, Any], Any]]] = {}
    for values, bracket in result.rows:
        groups.setdefault(tuple(values[k] for k in keys[1:]), []).append((values, bracket))
    lo, hi = spec.lo * y_factor, spec.hi * y_factor
    ticks = None
    for n, (other, rows) in enumerate(groups.items()):
        xs, ticks = _x([v[x_key] for v, _ in rows])
        if ticks is None:
            xs = [x * x_factor for x in xs]
        # the boundary: breaks-at; held to hi: hi (nothing above it was tried)
        ys = [(b.breaks_at if b.boundary is not None else spec.hi) * y_factor for _, b in rows]
        below = [y - (b.holds_at if b.holds_at is not None else spec.lo) * y_factor
                 for y, (_, b) in zip(ys, rows)]
        colour = f"C{n}"
        label = ", ".join(f"{k}={v}" for k, v in zip(keys[1:], other))
        ax.errorbar(xs, ys, yerr=[below, [0.0] * len(ys)], color=colour, marker="o",
                    capsize=4, lw=1.4, label=(label + ": " if label else "")
                    + f"boundary ({spec.rule} of {spec.seeds} seeds breaks)")
        if n == 0:
            ax.fill_between(xs, ys, hi, color="#d62828", alpha=0.13, step=None,
                            label=f"breaks {spec.property}")
            ax.fill_between(xs, lo, ys, color="#2a9d8f", alpha=0.10, label="holds")
        for x, y, (_, b) in zip(xs, ys, rows):
            if b.verdict == "holds up to hi":
                ax.annotate("holds up to hi", (x, y), textcoords="offset points",
                            xytext=(0, -14), ha="center", fontsize=7)
            elif b.verdict == "fails at lo":
                ax.annotate("fails at lo", (x, y), textcoords="offset points",
                            xytext=(0, 6), ha="center", fontsize=7)
    if ticks is not None:
        ax.set_xticks(range(len(ticks)), ticks)
    ax.set_ylim(lo, hi + 0.04 * (hi - lo))
    ax.set_xlabel(x_label)
    ax.set_ylabel(f"{y_label}: smallest that breaks it")
    ax.set_title(f"{name}: where {spec.property} breaks\n(bars: the bracket [holds, breaks], "
                 f"tolerance {spec.tolerance:g}; {spec.seeds} seeds, {spec.rule} breaking it)",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best", framealpha=0.9)
    fig.tight_layout()
    return fig
