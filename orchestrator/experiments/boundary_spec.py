"""The `boundary:` section of an experiment file, checked (orchestrator/experiments/
boundary.py bisects it): which property, which magnitude over [lo, hi] to what tolerance, the
swept values of the map's other axis, the seeds and the rule that combines them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from orchestrator.experiments.checker import PROPERTY_NAMES
from protocol.scenario.errors import ScenarioError

MARGIN_PROPERTIES = ("no_collision", "clearance", "reconverges",
                     "no_velocity_jump_outside_faults", "formation_holds")
"""The checker's properties with a signed margin: the ones a boundary can be bisected on."""
RULES = ("any", "majority", "all")
BOUNDARY_KEYS = ("property", "magnitude", "range", "tolerance", "swept", "seeds", "rule")


@dataclass(frozen=True)
class BoundarySpec:
    property: str
    magnitude: str
    lo: float
    hi: float
    tolerance: float
    swept: tuple[tuple[str, tuple[Any, ...]], ...]
    seeds: int
    rule: str = "any"

    def sweep(self) -> dict[str, list[Any]]:
        """The sweep load_experiment validates: every swept value, the magnitude at lo, hi."""
        return {**{k: list(v) for k, v in self.swept}, self.magnitude: [self.lo, self.hi]}


def _number(value: Any, key: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(key, f"expected a number, got {value!r}", source)
    return float(value)


def parse_boundary(data: Any, sweep: dict[str, Any], repetitions: Any, timeline: Any,
                   source: str) -> BoundarySpec:
    """The `boundary:` section, checked: a ScenarioError names the first bad key. `timeline`:
    the file's faults, process events and set, where the magnitude's and each swept key's
    `${name}` must appear."""
    if not isinstance(data, dict):
        raise ScenarioError("boundary", "expected a mapping (property, magnitude, range, "
                            "tolerance, swept, seeds, rule)", source)
    for key in data:
        if key not in BOUNDARY_KEYS:
            raise ScenarioError(f"boundary.{key}", f"unknown key (known: "
                                f"{', '.join(BOUNDARY_KEYS)})", source)
    if sweep:
        raise ScenarioError("sweep", "an experiment with a boundary has no sweep of its own: "
                            "its axes are boundary.swept and boundary.magnitude", source)
    for key in ("property", "magnitude", "range", "tolerance", "swept"):
        if key not in data:
            raise ScenarioError(f"boundary.{key}", "missing required key", source)
    name = data["property"]
    if name not in MARGIN_PROPERTIES:
        kind = "has no robustness margin" if name in PROPERTY_NAMES else "unknown property"
        raise ScenarioError("boundary.property", f"{kind} {name!r} (a boundary needs one of: "
                            f"{', '.join(MARGIN_PROPERTIES)})", source)
    magnitude = data["magnitude"]
    if not isinstance(magnitude, str) or not magnitude:
        raise ScenarioError("boundary.magnitude", f"expected a key name, got {magnitude!r}",
                            source)
    span = data["range"]
    if not isinstance(span, list) or len(span) != 2:
        raise ScenarioError("boundary.range", f"expected [lo, hi], got {span!r}", source)
    lo, hi = (_number(v, "boundary.range", source) for v in span)
    if lo >= hi:
        raise ScenarioError("boundary.range", f"lo {lo:g} >= hi {hi:g}", source)
    tolerance = _number(data["tolerance"], "boundary.tolerance", source)
    if tolerance <= 0:
        raise ScenarioError("boundary.tolerance", f"must be > 0, got {tolerance:g}", source)
    swept = data["swept"]
    if not isinstance(swept, dict) or not swept or \
            not all(isinstance(v, list) and v for v in swept.values()):
        raise ScenarioError("boundary.swept", "expected a mapping of key -> non-empty list",
                            source)
    if magnitude in swept:
        raise ScenarioError(f"boundary.swept.{magnitude}", "is the magnitude: it is bisected, "
                            "not swept", source)
    seeds = data.get("seeds", repetitions if isinstance(repetitions, int) else 1)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ScenarioError("boundary.seeds", f"must be an integer >= 1, got {seeds!r}",
                            source)
    rule = data.get("rule", "any")
    if rule not in RULES:
        raise ScenarioError("boundary.rule", f"must be one of {', '.join(RULES)}, got "
                            f"{rule!r}", source)
    used = repr(timeline)
    for key, placeholder in [("boundary.magnitude", magnitude),
                             *[(f"boundary.swept.{k}", k) for k in swept]]:
        if f"${{{placeholder}}}" not in used:
            raise ScenarioError(key, f"${{{placeholder}}} appears nowhere in the faults, "
                                "process events or set: it would change nothing", source)
    return BoundarySpec(name, magnitude, lo, hi, tolerance,
                        tuple((str(k), tuple(v)) for k, v in swept.items()), seeds, rule)


