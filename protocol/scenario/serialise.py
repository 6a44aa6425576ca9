"""A `Scenario` back to plain data (lists, dicts, floats, strings), the inverse of
`parse_scenario`: `parse_scenario(scenario_to_dict(s)) == s`. It is how a scenario travels to
robots on other machines and how a run folder records it."""

from __future__ import annotations

import math
from typing import Any

from protocol.scenario.sections.ros2 import ros2_to_dict
from protocol.scenario.spec import CircleObstacle, ObstacleSpec, ReferenceSpec, Scenario


def _reference_to_dict(ref: ReferenceSpec) -> dict[str, Any]:
    out: dict[str, Any] = {"kind": ref.kind}
    for key, value in vars(ref).items():
        if key != "kind":
            out[key] = list(value) if isinstance(value, tuple) else value
    return out


def _obstacle_to_dict(o: ObstacleSpec) -> dict[str, Any]:
    if isinstance(o, CircleObstacle):
        return {"kind": "circle", "center": list(o.center), "sigma": o.sigma, "radius": o.radius}
    return {"kind": "polygon", "vertices": [list(v) for v in o.vertices], "sigma": o.sigma}


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """Plain data (lists, dicts, floats, strings) that `parse_scenario` reads back unchanged."""
    c, se, lim, mt = s.controller, s.sensing, s.limits, s.metrics
    return {
        "schema": s.schema,
        "name": s.name,
        "robots": [{"id": r.id, "pose": list(r.pose), "z": list(r.z)} for r in s.robots],
        "leader": s.leader,
        "graph": {"edges": [[e.a, e.b, e.weight] for e in s.edges]},
        "gains": {"gamma": s.gains.gamma, "lambda": s.gains.lam, "k": s.gains.k},
        "control_point_distance": s.control_point_distance,
        "dt": s.dt,
        "duration": s.duration,
        "transition_time": s.transition_time,
        "reference": _reference_to_dict(s.reference),
        "obstacles": [_obstacle_to_dict(o) for o in s.obstacles],
        "robot_security_distance": s.robot_security_distance,
        "robot_radius": s.robot_radius,
        "controller": {"transition": c.transition, "release": c.release,
                       "neighbour_velocity": c.neighbour_velocity,
                       "exact_tolerance": c.exact_tolerance,
                       "exact_max_rounds": c.exact_max_rounds, "law": c.law},
        "sensing": {"mode": se.mode, "beams": se.beams, "max_range": se.max_range,
                    "noise_std": se.noise_std, "seed": se.seed},
        "limits": {"v_max": lim.v_max, "omega_max": lim.omega_max},
        "metrics": {"startup_window": mt.startup_window,
                    "accel_jump_threshold": mt.accel_jump_threshold,
                    "alpha_jump_threshold": mt.alpha_jump_threshold},
        "faults": [{"model": f.model, **{k: list(v) if isinstance(v, tuple) else v
                                         for k, v in f.params},
                    "kinds": list(f.kinds), "senders": list(f.senders),
                    "receivers": list(f.receivers), "start": f.start,
                    "stop": None if math.isinf(f.stop) else f.stop} for f in s.faults],
        "process_events": [{"action": e.action, "robot": e.robot, "at": e.at}
                           for e in s.process_events],
        "on_robot_loss": {"action": s.on_robot_loss.action, "command": s.on_robot_loss.command,
                          "hold_s": s.on_robot_loss.hold_s},
        "seed": s.seed,
        **({"placement": dict(s.placement)} if s.placement else {}),
        **({"ros2": ros2_to_dict(s.ros2)} if s.ros2 is not None else {}),
    }
