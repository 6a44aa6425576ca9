"""A pure checker over one recorded run: named properties, each with pass/fail and its figure.

`check(scenario, history, arrays)` looks only at what the run recorded: the trajectory arrays
and its history, the entries of `history.jsonl` (orchestrator/run/history.py): the network faults,
what the nemesis did, what the world saw, and for a fleet the messages per link and the exit
codes. Nothing here runs anything.

Each property is a small function of the recorded run (`Recorded`) that returns its verdict, or
None where it does not apply to the run at all; `PROPERTIES` lists them in the order the report
(`check.json`) gives them, and `check` composes them. A new property is one more function there.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from engine.metrics import compute_metrics
from orchestrator.run.history import NETWORK_FAULT
from protocol.scenario.spec import Scenario


@dataclass(frozen=True)
class CheckOptions:
    clearance_tolerance: float = 0.05
    """How much deeper inside a security distance than the run without faults a robot may get
    (or than the security distance itself, without that run) [m]."""
    reconverge_within: float = 20.0
    """The formation must be back within this long after the last fault heals [s]."""
    spread_threshold: float = 0.05
    """'In formation': virtual agents within this of their mean [m]."""
    jump_accel: float | None = None
    """Largest |dv| / dt of an applied command allowed outside fault windows [m/s^2] (None: the
    scenario's `metrics.accel_jump_threshold`)."""


@dataclass(frozen=True)
class Property:
    name: str
    passed: bool | None
    """None: the property does not apply to this run (e.g. nothing to re-converge from)."""
    figure: float | int | None
    detail: str
    limit: float | None = None
    """The bound the figure was held to, where it has one."""


History = list[dict[str, Any]]


@dataclass
class Recorded:
    """One recorded run as the properties read it."""

    s: Scenario
    history: History
    arrays: dict[str, np.ndarray]
    options: CheckOptions = field(default_factory=CheckOptions)
    fault_free_clearance: float | None = None
    """The smallest clearance of the same scenario without its faults, where it is known."""

    def entries(self, event: str) -> History:
        return [e for e in self.history if e.get("event") == event]

    @property
    def process_ops(self) -> History:
        """The nemesis' operations on processes (not the network faults' windows)."""
        return [e for e in self.entries("nemesis") if e.get("action") != NETWORK_FAULT]

    @cached_property
    def metrics(self) -> dict[str, Any]:
        return compute_metrics(self.s, self.arrays, 1.0)

    @cached_property
    def windows(self) -> list[tuple[float, float]]:
        return fault_windows(self.history, self.s)

    @property
    def fleet(self) -> bool:
        """A fleet run's history ends with what its processes reported (the world's events,
        the messages, the exit codes): the `processes` entry says that account is there."""
        return bool(self.entries("processes"))

    def last(self, event: str) -> dict[str, Any] | None:
        found = self.entries(event)
        return found[-1] if found else None


def formation_spread(alpha_v: np.ndarray) -> np.ndarray:
    """[T] largest distance of a virtual agent from the virtual centre."""
    centre = alpha_v.mean(axis=1, keepdims=True)
    return np.sqrt(((alpha_v - centre) ** 2).sum(-1)).max(axis=1)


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
            if e["type"] == "start":
                opened[e["fault"]] = e["at"]
            elif e["type"] == "end" and e["fault"] in opened:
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
    return Property("no_collision", run.metrics["collisions"] == 0, run.metrics["collisions"],
                    "contact events between robot bodies and obstacles")


def clearance_limit(tolerance: float, fault_free: float | None) -> float:
    """The least clearance a run may have: no deeper inside a security circle than the same
    scenario without faults gets by itself (the law regulates the distance to sigma, and may
    dip under it on its own), by more than `tolerance`; a run that stays outside every
    security circle passes whatever the run without faults did."""
    return min(0.0, fault_free if fault_free is not None else 0.0) - tolerance


def clearance(run: Recorded) -> Property:
    tolerance = run.options.clearance_tolerance
    smallest = run.metrics["min_clearance"]
    base = run.fault_free_clearance
    limit = clearance_limit(tolerance, base)
    against = (f"the run without faults: {base:.4f} m" if base is not None
               else "no run without faults to compare with")
    return Property("clearance", smallest >= limit, round(smallest, 4),
                    f"smallest clearance (distance - sigma) >= {limit:.4f} m: {tolerance} m "
                    f"below the lower of 0 and {against}", round(limit, 4))


def reconverges(run: Recorded) -> Property:
    s, t, o = run.s, run.arrays["t"], run.options
    heal = max((stop for _, stop in run.windows), default=None)
    if heal is None or heal >= s.duration:
        return Property("reconverges", None, None, "not applicable: no fault, or a fault "
                        "that lasts to the end of the run")
    spread = formation_spread(run.arrays["alpha_v"])
    after = np.nonzero((t >= heal) & (spread < o.spread_threshold))[0]
    settled = float(t[after[0]] - heal) if after.size else None
    ok = settled is not None and settled <= o.reconverge_within
    return Property("reconverges", ok, None if settled is None else round(settled, 3),
                    f"spread < {o.spread_threshold} m within {o.reconverge_within} s after the "
                    f"last fault healed (t = {heal:g} s); figure: seconds taken")


def no_velocity_jump_outside_faults(run: Recorded) -> Property:
    s, t = run.s, run.arrays["t"]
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
    limit = run.options.jump_accel if run.options.jump_accel is not None else \
        s.metrics.accel_jump_threshold
    return Property("no_velocity_jump_outside_faults", worst <= limit, round(worst, 4),
                    f"largest |dv| / dt of the applied commands outside fault windows "
                    f"<= {limit:g} m/s^2")


def process_faults_as_planned(run: Recorded) -> Property | None:
    """The robots the world lost and let back are those the scenario's process events name,
    in order (only where the world's account is in the history: a fleet run)."""
    planned = run.s.process_events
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
    no_collision, clearance, reconverges, no_velocity_jump_outside_faults,
    process_faults_as_planned, graph_stayed_connected, runtime_lost_nothing,
    corruption_always_detected, every_process_ended)
"""The checker's properties, in the order of its report."""


def check(s: Scenario, history: History, arrays: dict[str, np.ndarray],
          options: CheckOptions = CheckOptions(),
          fault_free_clearance: float | None = None) -> list[Property]:
    """`fault_free_clearance`: the smallest clearance of `s` without its faults and process
    events (the clearance property is held to it)."""
    run = Recorded(s, history, arrays, options, fault_free_clearance)
    return [p for prop in PROPERTIES if (p := prop(run)) is not None]


def as_dicts(props: list[Property]) -> list[dict[str, Any]]:
    return [asdict(p) for p in props]
