"""What a fleet run's statistics say: the message table per link, and a realtime run's health
(missed periods, stale inputs, late ticks, the cores it kept busy)."""

from __future__ import annotations

from typing import Any

from protocol.scenario.spec import Scenario
from protocol.wire import keys


def link_table(processes: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per (publishing key, receiving process): sent by the publisher, received and
    rejected by that receiver (in all and by the decoder's reason)."""
    sent: dict[str, int] = {}
    for body in processes.values():
        sent.update(body.get("sent", {}))
    rows = []
    for receiver, body in sorted(processes.items()):
        for key, count in sorted(body.get("received", {}).items()):
            reasons = body.get("rejected", {}).get(key, {})
            rows.append({"key": key, "to": receiver, "sent": sent.get(key), "received": count,
                         "rejected": sum(reasons.values()), "rejected_by": dict(reasons)})
    return rows


CPU_BOUND_FRACTION = 0.85
"""A realtime run that missed periods while this share of the machine's cores was busy, by its
own processes or by any work, is told so (`cpu_bound_hint`)."""


def realtime_summary(stats: dict[str, Any], s: Scenario,
                     cores: int | None = None) -> dict[str, Any]:
    """Realtime health. A robot-period is missed when the command the world applied over it was
    not computed from that period's sensing (it was late or lost). Stale-input periods are those
    where a robot computed with a neighbour state older than its sensing; late ticks are loop
    wake-ups more than a quarter period late. With `cores` (every process on this machine,
    which has that many): how many of them the run's processes kept busy, their loops' CPU
    (and the router's) over the world's wall time, since a realtime fleet that wants more than
    the cores give misses periods whatever else is right."""
    procs = stats["processes"]
    world = procs.get(keys.WORLD, {})
    slots = s.steps * len(s.robots)
    agents = [p for name, p in procs.items() if name != keys.WORLD]
    ages = [p["message_age_ms"] for p in agents if "message_age_ms" in p]
    busy: dict[str, Any] = {}
    if cores and world.get("wall_s"):
        cpu = sum(p.get("loop_cpu_s", 0.0) for p in procs.values()) + sum(
            r.get("cpu_s", 0.0) for r in stats.get("routers", {}).values())
        busy = {"cpu_cores_used": cpu / world["wall_s"], "cpu_cores": cores,
                "machine_busy": stats.get("orchestrator", {}).get("machine_busy")}
    return {**busy,
        "missed_periods": world.get("missed_commands", 0),
        "missed_period_fraction": world.get("missed_commands", 0) / slots if slots else 0.0,
        "stale_input_periods": sum(p.get("stale_inputs", 0) for p in agents),
        "late_ticks_world": world.get("late_ticks", 0),
        "late_ticks_agents": sum(p.get("late_ticks", 0) for p in agents),
        "message_age_ms_p50_max": max((a["p50"] for a in ages), default=None),
        "message_age_ms_p99_max": max((a["p99"] for a in ages), default=None),
        "command_age_ms": world.get("command_age_ms"),
    }


def cpu_bound_hint(metrics: dict[str, Any]) -> str | None:
    """What to tell a realtime run that missed periods with the machine's cores busy: by its
    own processes, or by other work on the machine."""
    used, cores = metrics.get("cpu_cores_used"), metrics.get("cpu_cores")
    if used is None or not cores or metrics.get("missed_period_fraction", 0.0) <= 0.01:
        return None
    if used >= CPU_BOUND_FRACTION * cores:
        return (f"the run's processes kept {used:.2f} of this machine's {cores} cores busy: "
                "the cores are the limit (fewer robots, a longer dt, or the fleet over several "
                "hosts)")
    machine = metrics.get("machine_busy")
    if machine is not None and machine >= CPU_BOUND_FRACTION:
        return (f"this machine's cores were {machine * 100:.0f} % busy, the run's processes "
                f"using {used:.2f} of its {cores}: other work on the machine took the CPU the "
                "run needed")
    return None
