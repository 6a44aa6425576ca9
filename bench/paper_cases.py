"""The figures the docs quote about the paper's cases and the decisions' demonstrations.

    python bench/paper_cases.py [--case LABEL ...]

Each case is a shipped config with the overrides the docs state, run in-process as
`fleet sim CONFIG --set ...` runs it (the same run, bit for bit). It prints the run's metrics
(`metrics.json`) and what the docs say beyond them: every contact (who touched what, when), when
each robot first avoids, the longest stretch the leader stays at one static obstacle, the
reference's top speed, where the largest command changes happen and whether the nearest
obstacle switched there. tests/test_paper_cases.py holds the same figures.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))

from engine.metrics import compute_metrics  # noqa: E402
from engine.runner import simulate  # noqa: E402
from protocol.scenario.spec import Scenario  # noqa: E402
from protocol.scenario.loading import load_scenario  # noqa: E402
from engine.metrics import contact_events  # noqa: E402
from model.sensing import ObstacleField, polygon_nearest  # noqa: E402

SLOW_POLYGONS = ("reference.line_duration=70", "reference.sine_duration=40", "duration=130")

CASES: dict[str, tuple[str, tuple[str, ...]]] = {
    "4-agents": ("paper-4-agents", ()),
    "4-agents literal": ("paper-4-agents", ("controller.transition=literal",)),
    "4-agents exact": ("paper-4-agents", ("controller.neighbour_velocity=exact",)),
    "10-agents": ("paper-10-agents", ()),
    "10-agents release paper": ("paper-10-agents", ("controller.release=paper",)),
    "10-agents exact": ("paper-10-agents", ("controller.neighbour_velocity=exact",)),
    "5-polygons": ("paper-5-polygons", ()),
    "5-polygons slowed x10": ("paper-5-polygons", SLOW_POLYGONS),
    "3-line": ("paper-3-line", ()),
    "3-circle": ("paper-3-circle", ()),
}
"""label -> (config in configs/, `--set` overrides)."""

NEAR_M = 0.02
"""A control point within this of an obstacle's security boundary (or inside it) is "at" it."""


def obstacle_names(s: Scenario) -> list[str]:
    """Static obstacles in the order of `contact_events` (circles, then polygons), each named by
    its kind and its place in the config's list (1-based) or its centre."""
    field = ObstacleField.from_scenario(s)
    circles = [f"column ({x:g}, {y:g})" for x, y in zip(field.circle_x, field.circle_y)]
    polygons = [f"polygon {p + 1}" for p in range(len(field.polygon_start))]
    return circles + polygons


def static_clearance(s: Scenario, points: np.ndarray) -> np.ndarray:
    """points [T,2] -> [T,K]: distance to each static obstacle's security boundary [m]
    (negative inside), circles then polygons."""
    field = ObstacleField.from_scenario(s)
    columns = []
    for x, y, radius, sigma in zip(field.circle_x, field.circle_y, field.circle_radius,
                                   field.circle_sigma):
        columns.append(np.hypot(points[:, 0] - x, points[:, 1] - y) - radius - sigma)
    for vertices, sigma in zip(field.polygons, field.polygon_sigma):
        _, dist, inside = polygon_nearest(points, vertices)
        columns.append(np.where(inside, -dist, dist) - sigma)
    return np.stack(columns, axis=-1) if columns else np.zeros((len(points), 0))


def longest_stretch(mask: np.ndarray, t: np.ndarray) -> tuple[float, float | None, float | None]:
    """(duration [s], first t, last t) of the longest run of True rows."""
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    best, start, current, begun = 0, None, 0, 0
    for k, flag in enumerate(mask):
        current = current + 1 if flag else 0
        if current == 1:
            begun = k
        if current > best:
            best, start = current, begun
    if start is None:
        return 0.0, None, None
    return best * dt, float(t[start]), float(t[start + best - 1])


def contacts(s: Scenario, pose: np.ndarray, t: np.ndarray) -> list[dict[str, Any]]:
    """Every contact onset (the events `collisions` counts): robot, what it touched, when."""
    n, names = len(s.robots), obstacle_names(s)
    events = []
    for k, i, j in contact_events(s, pose):
        other = s.robot_ids[j] if j < n else names[j - n]
        events.append({"robot": s.robot_ids[i], "with": other, "t": float(t[k])})
    return events


def nearest_switches(s: Scenario, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Ideal sensing's choice per robot and step (the candidate with the smallest clearance:
    circles, then the other robots; polygons after them) and how many candidates are inside
    their security distance. Returns (nearest [T,N] index, inside [T,N] count, names)."""
    t_rows, n, _ = alpha.shape
    static = np.stack([static_clearance(s, alpha[:, i]) for i in range(n)], axis=1)  # [T,N,K]
    field = ObstacleField.from_scenario(s)
    c = len(field.circle_x)
    between = (np.linalg.norm(alpha[:, :, None] - alpha[:, None, :], axis=-1)
               - s.robot_security_distance)
    between[:, np.arange(n), np.arange(n)] = np.inf
    candidates = np.concatenate([static[..., :c], between, static[..., c:]], axis=-1)
    names = obstacle_names(s)
    labels = names[:c] + list(s.robot_ids) + names[c:]
    return candidates.argmin(axis=-1), (candidates < 0).sum(axis=-1), labels


def measure(config: str, overrides: tuple[str, ...] = ()) -> dict[str, Any]:
    """One case: its metrics and the figures beyond them."""
    s = load_scenario(ROOT / "configs" / f"{config}.yaml", list(overrides))
    traj = simulate(s)
    arrays = traj.arrays()
    m = compute_metrics(s, arrays, traj.wall_s)
    t, alpha, h = arrays["t"], arrays["alpha"], arrays["h"]
    leader = s.index_of(s.leader)
    names = obstacle_names(s)
    first_avoid = {rid: float(t[np.argmax(h[:, i] > 0)])
                   for i, rid in enumerate(s.robot_ids) if h[:, i].max() > 0}
    at_obstacle = static_clearance(s, alpha[:, leader]) < NEAR_M
    held = max(((longest_stretch(at_obstacle[:, k], t), names[k]) for k in range(len(names))),
               default=((0.0, None, None), None))
    speed = np.linalg.norm(np.diff(arrays["reference"], axis=0), axis=1) / s.dt
    applied = arrays["cmd_applied"]
    change = np.abs(np.diff(applied, axis=0))
    change[t[:-1] < s.metrics.startup_window] = 0.0
    largest = {}
    nearest, inside, labels = nearest_switches(s, alpha)
    for axis, name in ((0, "dv"), (1, "dw")):
        k, i = np.unravel_index(int(change[..., axis].argmax()), change.shape[:2])
        largest[name] = {"value": float(change[k, i, axis]), "robot": s.robot_ids[i],
                         "t": float(t[k]),
                         "nearest": [labels[j] for j in nearest[max(k - 1, 0):k + 3, i]]}
    jump = ((change[..., 0] > m["jump_thresholds"]["accel_m_s2"] * s.dt)
            | (change[..., 1] > m["jump_thresholds"]["alpha_rad_s2"] * s.dt))
    switch = (nearest[1:] != nearest[:-1]) & ((inside[1:] >= 2) | (inside[:-1] >= 2))
    near_switch = np.zeros_like(switch)
    for shift in range(-2, 3):
        near_switch |= np.roll(switch, shift, axis=0)
    return {
        "config": f"configs/{config}.yaml", "overrides": list(overrides), "metrics": m,
        "contacts": contacts(s, arrays["pose"], t),
        "first_avoid_s": first_avoid,
        "leader_longest_at_obstacle": {"obstacle": held[1], "s": held[0][0],
                                       "from": held[0][1], "to": held[0][2]},
        "leader_final_pose": [float(v) for v in arrays["pose"][-1, leader]],
        "leader_final_control_point": [float(v) for v in alpha[-1, leader]],
        "reference_top_speed": {"m_s": float(speed.max()), "t": float(t[int(speed.argmax())])},
        "largest_change": largest,
        "jumps_within_2_steps_of_a_switch": int((jump & near_switch).sum()),
    }


def run(cases: list[str] | None = None) -> dict[str, dict[str, Any]]:
    """label -> `measure` of each case (all of CASES by default)."""
    return {label: measure(*CASES[label]) for label in (cases or list(CASES))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", action="append", choices=list(CASES),
                        help="only this case (repeatable)")
    args = parser.parse_args()
    for label, result in run(args.case).items():
        m = result.pop("metrics")
        print(f"== {label}: fleet sim {result['config']}"
              + "".join(f" --set {o}" for o in result["overrides"]))
        for key in ("final_virtual_centre", "final_formation_spread",
                    "leader_tracking_error_final", "min_clearance", "collisions", "max_dv",
                    "max_dw", "velocity_jumps", "avoidance_activated", "max_omega_dt",
                    "warnings"):
            print(f"  {key}: {json.dumps(m[key])}")
        for key, value in result.items():
            if key not in ("config", "overrides"):
                print(f"  {key}: {json.dumps(value)}")


if __name__ == "__main__":
    main()
