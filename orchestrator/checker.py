"""A pure checker over one recorded run: named properties, each with pass/fail and its figure.

`check(scenario, history, arrays)` looks only at what the run recorded: the trajectory arrays,
and the history (fault windows applied, per-process message statistics and exit codes when the
run was a fleet). Nothing here runs anything.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from orchestrator.metrics import compute_metrics
from protocol.scenario.spec import Scenario


@dataclass(frozen=True)
class CheckOptions:
    clearance_tolerance: float = 0.05
    """How far inside a security distance a robot may get [m]."""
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


def formation_spread(alpha_v: np.ndarray) -> np.ndarray:
    """[T] largest distance of a virtual agent from the virtual centre."""
    centre = alpha_v.mean(axis=1, keepdims=True)
    return np.sqrt(((alpha_v - centre) ** 2).sum(-1)).max(axis=1)


def fault_windows(history: dict[str, Any], s: Scenario) -> list[tuple[float, float]]:
    """When faults act: each network fault's window, and each robot's time away, from a kill
    or freeze to the restart or thaw that heals it (to the end of the run if none does)."""
    windows = [(f["start"], f["stop"] if f["stop"] is not None else s.duration)
               for f in history.get("faults", [])]
    away: dict[str, float] = {}
    for e in history.get("process_events", []):
        if e["action"] in ("kill", "freeze"):
            away[e["robot"]] = e["start"]
        elif e["robot"] in away:
            windows.append((away.pop(e["robot"]), e["start"]))
    windows += [(start, s.duration) for start in away.values()]
    return windows


def check(s: Scenario, history: dict[str, Any], arrays: dict[str, np.ndarray],
          options: CheckOptions = CheckOptions()) -> list[Property]:
    m = compute_metrics(s, arrays, 1.0)
    t = arrays["t"]
    out = [Property("no_collision", m["collisions"] == 0, m["collisions"],
                    "contact events between robot bodies and obstacles"),
           Property("clearance", m["min_clearance"] >= -options.clearance_tolerance,
                    round(m["min_clearance"], 4),
                    f"smallest clearance >= -{options.clearance_tolerance} m")]

    windows = fault_windows(history, s)
    heal = max((stop for _, stop in windows), default=None)
    if heal is not None and heal < s.duration:
        spread = formation_spread(arrays["alpha_v"])
        after = np.nonzero((t >= heal) & (spread < options.spread_threshold))[0]
        settled = float(t[after[0]] - heal) if after.size else None
        ok = settled is not None and settled <= options.reconverge_within
        out.append(Property("reconverges", ok, None if settled is None else round(settled, 3),
                            f"spread < {options.spread_threshold} m within "
                            f"{options.reconverge_within} s after the last fault healed "
                            f"(t = {heal:g} s); figure: seconds taken"))
    else:
        out.append(Property("reconverges", None, None, "not applicable: no fault, or a fault "
                            "that lasts to the end of the run"))

    in_window = np.zeros(len(t), dtype=bool)
    for start, stop in windows:
        in_window |= (t >= start) & (t < stop)
    quiet = (~in_window[:-1]) & (~in_window[1:]) & (t[:-1] >= s.metrics.startup_window)
    applied = arrays.get("cmd_applied", arrays["cmd"])     # what the robots did
    accel = np.abs(np.diff(applied[..., 0], axis=0))[quiet] / s.dt
    worst = float(accel.max(initial=0.0))
    limit = options.jump_accel if options.jump_accel is not None else \
        s.metrics.accel_jump_threshold
    out.append(Property("no_velocity_jump_outside_faults", worst <= limit, round(worst, 4),
                        f"largest |dv| / dt of the applied commands outside fault windows "
                        f"<= {limit:g} m/s^2"))

    planned = history.get("process_events", [])
    if planned and "world_events" in history:
        seen = [(e["event"], e["robot"]) for e in history["world_events"]
                if e["event"] in ("robot_lost", "robot_rejoined")]
        wanted = [("robot_lost" if e["action"] in ("kill", "freeze") else "robot_rejoined",
                   e["robot"])
                  for e in planned]
        out.append(Property("process_faults_as_planned", seen == wanted, len(seen),
                            f"the world saw {seen} for the planned {wanted}"))
    disconnected = [e for e in history.get("world_events", [])
                    if e["event"] == "graph_disconnected"]
    if disconnected:
        out.append(Property("graph_stayed_connected", False, len(disconnected),
                            f"disconnected: {disconnected[0]['components']} at step "
                            f"{disconnected[0]['step']}"))
    links = history.get("links")
    if links is not None:
        # a robot that was away (killed, frozen) misses what was sent meanwhile, by design
        away = {e["robot"] for e in history.get("process_events", [])}
        lost = [row for row in links if row["sent"] is not None and row["key"].endswith(
            "/state") and row["to"] not in away and row["received"] < row["sent"]]
        detail = ("every state message sent reached each subscriber (the fault layer drops "
                  "logically, after receipt)")
        if away:
            detail += f"; not counted: receivers that were away ({', '.join(sorted(away))})"
        out.append(Property("runtime_lost_nothing", not lost, len(lost), detail))
        undetected = sum(row.get("rejected_by", {}).get("undetected", 0) for row in links)
        out.append(Property("corruption_always_detected", undetected == 0, undetected,
                            "corrupted messages the decoder accepted (CRC-32 catches every "
                            "flip of up to 3 bits)"))
    codes = history.get("exit_codes")
    if codes is not None:
        bad = {name: code for name, code in codes.items() if code not in (0, None)}
        expected = set(history.get("killed", []))
        unexpected = {n: c for n, c in bad.items() if n not in expected}
        out.append(Property("every_process_ended", not unexpected and None not in codes.values(),
                            len(unexpected), f"exit codes {codes}"))
    return out


def as_dicts(props: list[Property]) -> list[dict[str, Any]]:
    return [asdict(p) for p in props]
