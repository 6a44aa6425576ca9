"""A pure checker over one recorded run: named properties, each with its verdict, its figure
and a signed robustness margin.

`check(scenario, history, arrays, options, baseline=...)` looks only at what the run recorded:
the trajectory arrays and its history, the entries of `history.jsonl`
(orchestrator/run/history.py): the network faults, what the nemesis did, what the world saw, and
for a fleet the messages per link and the exit codes. Nothing here runs anything.

Each property is a small function of the recorded run (`Recorded`) that returns its verdict, or
None where it does not apply to the run at all; `PROPERTIES` lists them in the order the report
(`check.json`) gives them, `PROPERTY_NAMES` their names, and `check` composes them (all, or the
experiment's `properties:` list). A new property is one more function there.

Robustness. A property with a margin (`Property.margin`) gives it in its own unit: positive, it
holds by that much; negative, it is broken by that much; `passed` is `margin >= 0`.

* `no_collision`: the smallest gap between two bodies over the run [m] (orchestrator/
  experiments/gaps.py: centre distance minus two radii, or distance to an obstacle's boundary
  minus the radius); figure: the contact events.
* `clearance`: the smallest clearance (distance - sigma) minus its limit [m].
* `reconverges`: the seconds left before its deadline (`reconverge_within` minus the time taken
  to be back in formation after the last fault healed); a run that never gets back has
  `-reconverge_within` (how late is unknown: it counts as late by a whole deadline).
* `no_velocity_jump_outside_faults`: the limit minus the worst |dv|/dt outside faults [m/s^2].
* `formation_holds`: the least, over t >= `hold_after`, of the bound minus the spread [m].

The others (process and fleet accounts) are yes or no: margin None.

Baseline. Every property is judged against the same scenario without faults and process
events (`Baseline`, orchestrator/experiments/baseline.py), so the paper's fault-free cases pass
every property: clearance may go `clearance_tolerance` deeper than the baseline's lowest (if
that is below 0); the jump limit is max(`jump_accel`, the baseline's worst after start-up +
`jump_tolerance`); the spread bound at time t is the baseline's spread within
`formation_window` of t (its envelope) + `formation_tolerance`; a run is back in formation when
its spread is under max(`spread_threshold`, that envelope). Why an envelope, not the
baseline's largest spread after `hold_after`: the 10-agent case spreads to 0.85 m while it
passes its obstacles and to 0.005 m between them; a bound of k x 0.85 m would pass a formation
that sits 0.8 m apart on the straight, and a pointwise bound would fail a run whose manoeuvre
comes a second later. Without a baseline the bounds are the options' own.

`robustness(name, s, history, arrays, options, baseline)` is one property's margin (None where
it does not apply or has none), computing that property only: the fault search calls it once
per schedule tried (measured on the paper's 10 agents over 7200 steps: no_collision 26 ms, its
gap and its contact count; formation_holds 3 ms; the others under 0.1 ms; the run itself takes
0.6 to 7 s).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from engine.metrics import count_collisions
from orchestrator.experiments.baseline import Baseline, formation_spread
from orchestrator.experiments.gaps import smallest_gap
from orchestrator.run.history import NETWORK_FAULT
from protocol.scenario.spec import Scenario

__all__ = ["Baseline", "CheckOptions", "PROPERTIES", "PROPERTY_NAMES", "Property", "Recorded",
           "as_dicts", "check", "fault_windows", "formation_spread", "robustness"]


@dataclass(frozen=True)
class CheckOptions:
    clearance_tolerance: float = 0.05
    """How much deeper inside a security distance than the run without faults a robot may get
    (or than the security distance itself, without that run) [m]."""
    reconverge_within: float = 20.0
    """The formation must be back within this long after the last fault heals [s]."""
    spread_threshold: float = 0.05
    """'In formation': virtual agents within this of their mean [m] (or as far as the
    baseline's spread envelope, where it is larger)."""
    jump_accel: float | None = None
    """Largest |dv| / dt of an applied command allowed outside fault windows [m/s^2] (None: the
    scenario's `metrics.accel_jump_threshold`), unless the baseline's worst is higher."""
    jump_tolerance: float = 0.5
    """How much more than the baseline's worst |dv| / dt after start-up a run may reach
    outside faults [m/s^2] (a quarter of the default threshold: 0.0125 m/s in a 25 ms step)."""
    hold_after: float = 20.0
    """formation_holds judges the spread from this time on [s] (the paper's cases converge
    within 15 s from their start poses without faults)."""
    formation_tolerance: float = 0.105
    """How much wider than the baseline's spread envelope the formation may get [m] (one
    robot radius of the paper's robots)."""
    formation_window: float = 5.0
    """The baseline's spread envelope takes its largest spread within this either side [s]."""


@dataclass(frozen=True)
class Property:
    name: str
    passed: bool | None
    """None: the property does not apply to this run (e.g. nothing to re-converge from)."""
    figure: float | int | None
    detail: str
    limit: float | None = None
    """The bound the figure was held to, where it has one."""
    margin: float | None = None
    """Robustness in the property's unit: >= 0 holds by that much, < 0 broken by that much
    (None: a yes-or-no property, or not applicable)."""


History = list[dict[str, Any]]


def _judged(name: str, margin: float, figure: float | int | None, detail: str,
            limit: float | None = None) -> Property:
    """A property with a margin: passed is margin >= 0, by construction."""
    return Property(name, bool(margin >= 0.0), figure, detail,
                    None if limit is None else round(limit, 4), round(float(margin), 6))


@dataclass
class Recorded:
    """One recorded run as the properties read it."""

    scenario: Scenario
    history: History
    arrays: dict[str, np.ndarray]
    options: CheckOptions = field(default_factory=CheckOptions)
    baseline: Baseline | None = None
    """The same scenario without faults, where it is known."""
    clearance_override: float | None = None
    """The baseline's smallest clearance given alone (`check(fault_free_clearance=...)`)."""

    @property
    def fault_free_clearance(self) -> float | None:
        if self.clearance_override is not None:
            return self.clearance_override
        return self.baseline.min_clearance if self.baseline is not None else None

    def entries(self, event: str) -> History:
        return [e for e in self.history if e.get("event") == event]

    @property
    def process_ops(self) -> History:
        """The nemesis' operations on processes (not the network faults' windows)."""
        return [e for e in self.entries("nemesis") if e.get("action") != NETWORK_FAULT]

    @cached_property
    def windows(self) -> list[tuple[float, float]]:
        return fault_windows(self.history, self.scenario)

    @cached_property
    def spread(self) -> np.ndarray:
        """[T] the formation spread of the robots live at each step [m]."""
        return formation_spread(self.arrays["alpha_v"], self.arrays.get("live"))

    @cached_property
    def envelope(self) -> np.ndarray | None:
        """[T] the baseline's spread envelope on this run's steps (None without a baseline)."""
        if self.baseline is None:
            return None
        env = self.baseline.spread_envelope(self.options.formation_window)
        rows = len(self.arrays["t"])
        if env.size >= rows:
            return env[:rows]
        return np.concatenate([env, np.full(rows - env.size, env[-1] if env.size else 0.0)])

    @property
    def fleet(self) -> bool:
        """A fleet run's history ends with what its processes reported (the world's events,
        the messages, the exit codes): the `processes` entry says that account is there."""
        return bool(self.entries("processes"))

    def last(self, event: str) -> dict[str, Any] | None:
        found = self.entries(event)
        return found[-1] if found else None


def fault_windows(history: History, s: Scenario) -> list[tuple[float, float]]:
    """When faults act, from the nemesis' operations: each network fault's window from its
    start to its end (to the end of the run if none came), and each robot's time away, from a
    kill or freeze the nemesis carried out to the restart or thaw that heals it (to the end of
    the run if none does), at the times the scenario scheduled them."""
    windows: list[tuple[float, float]] = []
    opened: dict[int, float] = {}
    away: dict[str, float] = {}
    for e in history:
        if e.get("event") != "nemesis":
            continue
        if e.get("action") == NETWORK_FAULT:
            # an ok of f: start | end; older histories had one entry of type start | end
            edge = e.get("f") if e["type"] == "ok" else e["type"]
            if edge == "start":
                opened[e["fault"]] = e["at"]
            elif edge == "end" and e["fault"] in opened:
                windows.append((opened.pop(e["fault"]), e["at"]))
        elif e.get("type") != "ok":
            continue
        elif e["action"] in ("kill", "freeze"):
            away[e["robot"]] = e["at"]
        elif e["action"] in ("restart", "thaw") and e["robot"] in away:
            windows.append((away.pop(e["robot"]), e["at"]))
    windows += [(start, s.duration) for start in [*opened.values(), *away.values()]]
    return windows


# --- the properties --------------------------------------------------------------------------

def no_collision(run: Recorded) -> Property:
    gap = smallest_gap(run.scenario, run.arrays["pose"])
    contacts = count_collisions(run.scenario, np.asarray(run.arrays["pose"], dtype=float))
    where = (f"; smallest gap {gap.gap_m:.4f} m, {gap.between} at t = "
             f"{gap.step * run.scenario.dt:g} s" if gap.step >= 0 else "")
    margin = gap.gap_m if np.isfinite(gap.gap_m) else float("inf")
    return _judged("no_collision", margin, contacts,
                   f"contact events between robot bodies and obstacles{where}; margin: the "
                   "smallest gap between bodies [m]")


def clearance_limit(tolerance: float, fault_free: float | None) -> float:
    """The least clearance a run may have: no deeper inside a security circle than the same
    scenario without faults gets by itself (the law regulates the distance to sigma, and may
    dip under it on its own), by more than `tolerance`; a run that stays outside every
    security circle passes whatever the run without faults did."""
    return min(0.0, fault_free if fault_free is not None else 0.0) - tolerance


def clearance(run: Recorded) -> Property:
    tolerance = run.options.clearance_tolerance
    smallest = float(run.arrays["clearance"].min())
    base = run.fault_free_clearance
    limit = clearance_limit(tolerance, base)
    against = (f"the run without faults: {base:.4f} m" if base is not None
               else "no run without faults to compare with")
    return _judged("clearance", smallest - limit, round(smallest, 4),
                   f"smallest clearance (distance - sigma) >= {limit:.4f} m: {tolerance} m "
                   f"below the lower of 0 and {against}; margin: clearance - limit [m]", limit)


def _in_formation_bound(run: Recorded) -> np.ndarray | float:
    """'In formation' at each step: spread under the threshold, or under the baseline's
    envelope where the fault-free run is itself that far apart (an obstacle's passage)."""
    threshold = run.options.spread_threshold
    return threshold if run.envelope is None else np.maximum(threshold, run.envelope)


def reconverges(run: Recorded) -> Property:
    s, t, o = run.scenario, run.arrays["t"], run.options
    heal = max((stop for _, stop in run.windows), default=None)
    if heal is None or heal >= s.duration:
        return Property("reconverges", None, None, "not applicable: no fault, or a fault "
                        "that lasts to the end of the run (formation_holds judges those)")
    after = np.nonzero((t >= heal) & (run.spread < _in_formation_bound(run)))[0]
    settled = float(t[after[0]] - heal) if after.size else None
    margin = o.reconverge_within - settled if settled is not None else -o.reconverge_within
    against = "" if run.envelope is None else " (or the run without faults' spread then)"
    return _judged("reconverges", margin, None if settled is None else round(settled, 3),
                   f"spread < {o.spread_threshold} m{against} within {o.reconverge_within} s "
                   f"after the last fault healed (t = {heal:g} s); figure: seconds taken; "
                   "margin: seconds left (never: minus the deadline)", o.reconverge_within)


def jump_limit(run: Recorded) -> float:
    """The largest |dv| / dt allowed outside faults: the threshold, or the baseline's worst
    after start-up plus `jump_tolerance` where that is higher [m/s^2]."""
    o, s = run.options, run.scenario
    threshold = o.jump_accel if o.jump_accel is not None else s.metrics.accel_jump_threshold
    if run.baseline is None:
        return float(threshold)
    return max(float(threshold), run.baseline.worst_accel + o.jump_tolerance)


def no_velocity_jump_outside_faults(run: Recorded) -> Property:
    s, t = run.scenario, run.arrays["t"]
    in_window = np.zeros(len(t), dtype=bool)
    for start, stop in run.windows:
        in_window |= (t >= start) & (t < stop)
    quiet = (~in_window[:-1]) & (~in_window[1:]) & (t[:-1] >= s.metrics.startup_window)
    if not quiet.any():
        return Property("no_velocity_jump_outside_faults", None, None, "not applicable: "
                        "faults act over the whole run after start-up (nothing outside them)")
    applied = run.arrays.get("cmd_applied", run.arrays["cmd"])     # what the robots did
    accel = np.abs(np.diff(applied[..., 0], axis=0))[quiet] / s.dt
    worst = float(accel.max(initial=0.0))
    limit = jump_limit(run)
    against = ("" if run.baseline is None else
               f" (the threshold, or the run without faults' worst after start-up "
               f"{run.baseline.worst_accel:.4f} + {run.options.jump_tolerance:g})")
    return _judged("no_velocity_jump_outside_faults", limit - worst, round(worst, 4),
                   f"largest |dv| / dt of the applied commands outside fault windows "
                   f"<= {limit:g} m/s^2{against}; margin: limit - worst [m/s^2]", limit)


def formation_holds(run: Recorded) -> Property | None:
    """The spread stays under its bound from `hold_after` on, faults or not (so it judges a
    fault that lasts the whole run, where `reconverges` does not apply)."""
    o, t = run.options, run.arrays["t"]
    after = t >= o.hold_after
    if not after.any():
        return None
    base = (np.full(len(t), o.spread_threshold) if run.envelope is None else run.envelope)
    bound = (base + o.formation_tolerance)[after]
    spread = run.spread[after]
    slack = bound - spread
    worst = int(np.argmin(slack))
    against = ("the run without faults' spread within "
               f"{o.formation_window:g} s" if run.envelope is not None
               else f"{o.spread_threshold} m (no run without faults to compare with)")
    return _judged("formation_holds", float(slack[worst]), round(float(spread.max()), 4),
                   f"spread from t = {o.hold_after:g} s <= {against} + "
                   f"{o.formation_tolerance} m; figure: the largest spread; worst at t = "
                   f"{float(t[after][worst]):g} s (spread {float(spread[worst]):.4f} m); "
                   "margin: bound - spread there [m]", float(bound[worst]))


def process_faults_as_planned(run: Recorded) -> Property | None:
    """The robots the world lost and let back are those the scenario's process events name,
    in order (only where the world's account is in the history: a fleet run)."""
    planned = run.scenario.process_events
    if not planned or not run.fleet:
        return None
    seen = [(e["what"], e["robot"]) for e in run.entries("world")
            if e["what"] in ("robot_lost", "robot_rejoined")]
    wanted = [("robot_lost" if e.action in ("kill", "freeze") else "robot_rejoined", e.robot)
              for e in planned]
    return Property("process_faults_as_planned", seen == wanted, len(seen),
                    f"the world saw {seen} for the planned {wanted}")


def graph_stayed_connected(run: Recorded) -> Property | None:
    """Reported only when the world saw the graph come apart (then it failed)."""
    disconnected = [e for e in run.entries("world") if e["what"] == "graph_disconnected"]
    if not disconnected:
        return None
    return Property("graph_stayed_connected", False, len(disconnected),
                    f"disconnected: {disconnected[0]['components']} at step "
                    f"{disconnected[0]['step']}")


def runtime_lost_nothing(run: Recorded) -> Property | None:
    messages = run.last("messages")
    if messages is None:
        return None
    # a robot that was away (killed, frozen) misses what was sent meanwhile, by design
    away = {e["robot"] for e in run.process_ops}
    lost = [row for row in messages["links"] if row["sent"] is not None and row["key"].endswith(
        "/state") and row["to"] not in away and row["received"] < row["sent"]]
    detail = ("every state message sent reached each subscriber (the fault layer drops "
              "logically, after receipt)")
    if away:
        detail += f"; not counted: receivers that were away ({', '.join(sorted(away))})"
    return Property("runtime_lost_nothing", not lost, len(lost), detail)


def corruption_always_detected(run: Recorded) -> Property | None:
    messages = run.last("messages")
    if messages is None:
        return None
    undetected = sum(row.get("rejected_by", {}).get("undetected", 0)
                     for row in messages["links"])
    return Property("corruption_always_detected", undetected == 0, undetected,
                    "corrupted messages the decoder accepted (CRC-32 catches every flip of up "
                    "to 3 bits)")


def every_process_ended(run: Recorded) -> Property | None:
    """Every process exited with 0, but those the nemesis killed."""
    processes = run.last("processes")
    if processes is None:
        return None
    codes = processes["exit_codes"]
    bad = {name: code for name, code in codes.items() if code not in (0, None)}
    killed = {e["robot"] for e in run.process_ops
              if e["action"] == "kill" and e.get("signal") == "SIGKILL" and e["type"] != "invoke"}
    unexpected = {n: c for n, c in bad.items() if n not in killed}
    return Property("every_process_ended", not unexpected and None not in codes.values(),
                    len(unexpected), f"exit codes {codes}")


PROPERTIES: tuple[Callable[[Recorded], Property | None], ...] = (
    no_collision, clearance, reconverges, no_velocity_jump_outside_faults, formation_holds,
    process_faults_as_planned, graph_stayed_connected, runtime_lost_nothing,
    corruption_always_detected, every_process_ended)
"""The checker's properties, in the order of its report."""

PROPERTY_NAMES: tuple[str, ...] = tuple(p.__name__ for p in PROPERTIES)
"""The properties' names, as an experiment's `properties:` list and `check.json` give them."""
_BY_NAME = dict(zip(PROPERTY_NAMES, PROPERTIES))


def check(s: Scenario, history: History, arrays: dict[str, np.ndarray],
          options: CheckOptions = CheckOptions(),
          fault_free_clearance: float | None = None, baseline: Baseline | None = None,
          properties: tuple[str, ...] | None = None) -> list[Property]:
    """The properties that apply (those named in `properties`, default all), judged against
    `baseline` (the same scenario without faults; `fault_free_clearance` alone, its smallest
    clearance, is what older callers gave)."""
    run = Recorded(s, history, arrays, options, baseline, fault_free_clearance)
    chosen = PROPERTIES if properties is None else [_BY_NAME[name] for name in properties]
    return [p for prop in chosen if (p := prop(run)) is not None]


def robustness(name: str, s: Scenario, history: History, arrays: dict[str, np.ndarray],
               options: CheckOptions = CheckOptions(),
               baseline: Baseline | None = None) -> float | None:
    """Property `name`'s margin on one run (None: it does not apply, or has no margin); only
    that property is computed. A KeyError names an unknown property."""
    if name not in _BY_NAME:
        raise KeyError(f"unknown property {name!r} (known: {', '.join(PROPERTY_NAMES)})")
    found = _BY_NAME[name](Recorded(s, history, arrays, options, baseline))
    return None if found is None else found.margin


def as_dicts(props: list[Property]) -> list[dict[str, Any]]:
    return [asdict(p) for p in props]
