"""Run metrics computed from a recorded trajectory (pure; the same for `fleet sim` and runs of
the fleet)."""

from __future__ import annotations

from typing import Any

import numpy as np

from protocol.scenario import Scenario
from world.contacts import contact_matrix, count_contact_onsets
from world.sensing import ObstacleField

OMEGA_DT_WARNING = 0.5
"""|omega| dt above this [rad per step] means the control-point law is outrunning the sampling
(PAPER-NOTES 7)."""


def compute_metrics(s: Scenario, arrays: dict[str, np.ndarray], wall_s: float) -> dict[str, Any]:
    """Metrics of one run from the `trajectory.npz` arrays; also of an unfinished run's few or
    no rows (what is undefined without a row, such as the final centre, is None)."""
    t, alpha, alpha_v = arrays["t"], arrays["alpha"], arrays["alpha_v"]
    cmd, h = arrays["cmd"], arrays["h"]
    clearance, reference = arrays["clearance"], arrays["reference"]
    leader = s.index_of(s.leader)
    rows = int(t.shape[0])
    tracking = np.sqrt(((alpha[:, leader] - reference) ** 2).sum(-1))
    centre: list[float] | None = None
    spread: float | None = None
    if rows:
        last = alpha_v[-1].mean(axis=0)
        centre = [float(last[0]), float(last[1])]
        spread = float(np.sqrt(((alpha_v[-1] - last) ** 2).sum(-1)).max())

    after = t[:-1] >= s.metrics.startup_window        # step k -> k+1 with t_k past start-up
    dcmd = np.abs(np.diff(cmd, axis=0))[after]         # [T',N,2]
    max_dv = float(dcmd[..., 0].max(initial=0.0))
    max_dw = float(dcmd[..., 1].max(initial=0.0))
    jumps = int(((dcmd[..., 0] > s.metrics.dv_jump_threshold)
                 | (dcmd[..., 1] > s.metrics.dw_jump_threshold)).sum())

    field = ObstacleField.from_scenario(s)
    contacts = contact_matrix(field, arrays["pose"][..., :2], s.robot_radius)
    activated = [rid for i, rid in enumerate(s.robot_ids)
                 if float(h[:, i].max(initial=0.0)) > 0.0]
    max_omega_dt = float(np.abs(cmd[..., 1]).max(initial=0.0) * s.dt)
    metrics: dict[str, Any] = {
        "scenario": s.name,
        "robots": list(s.robot_ids),
        "steps": rows,
        "sim_time_s": float(rows * s.dt),
        "wall_s": float(wall_s),
        "real_time_factor": float(rows * s.dt / wall_s) if wall_s > 0 and rows else None,
        "final_virtual_centre": centre,
        "final_formation_spread": spread,
        "leader_tracking_error_final": float(tracking[-1]) if rows else None,
        "leader_tracking_error_max_after_startup": float(
            tracking[t >= s.metrics.startup_window].max(initial=0.0)),
        "min_clearance": float(clearance.min()) if clearance.size else None,
        "collisions": count_contact_onsets(contacts),
        "max_dv": max_dv,
        "max_dw": max_dw,
        "velocity_jumps": jumps,
        "avoidance_activated": activated,
        "max_omega_dt": max_omega_dt,
        "exact_rounds_max": int(arrays["exact_rounds"].max(initial=0)),
        "warnings": [],
    }
    if max_omega_dt > OMEGA_DT_WARNING:
        metrics["warnings"].append(
            f"largest |omega| dt is {max_omega_dt:.2f} rad per step (> {OMEGA_DT_WARNING}): the "
            "sampling period is too long for the commanded turn rates; consider a smaller dt or "
            "limits.omega_max (PAPER-NOTES 7)")
    return metrics


def summary_table(m: dict[str, Any]) -> str:
    if m["steps"] == 0:
        return f"  scenario  {m['scenario']}\n  no step was run"
    rows = [
        ("scenario", m["scenario"]),
        ("steps / sim time", f"{m['steps']} / {m['sim_time_s']:.1f} s"),
        ("wall time (stepping)", f"{m['wall_s']:.3f} s"
         + (f"  ({m['real_time_factor']:.0f}x real time)" if m["real_time_factor"] else "")),
        ("final virtual centre", "({:.4f}, {:.4f}) m".format(*m["final_virtual_centre"])),
        ("final formation spread", f"{m['final_formation_spread']:.4f} m"),
        ("leader tracking error (final)", f"{m['leader_tracking_error_final']:.4f} m"),
        ("min clearance", f"{m['min_clearance']:.4f} m"),
        ("collisions", str(m["collisions"])),
        ("max |dv| / |domega| per step", f"{m['max_dv']:.4f} m/s / {m['max_dw']:.4f} rad/s"),
        ("velocity jumps", str(m["velocity_jumps"])),
        ("avoidance activated", ", ".join(m["avoidance_activated"]) or "none"),
        ("max |omega| dt", f"{m['max_omega_dt']:.3f} rad"),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [f"  {k.ljust(width)}  {v}" for k, v in rows]
    lines += [f"  warning: {w}" for w in m["warnings"]]
    return "\n".join(lines)
