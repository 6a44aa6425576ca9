"""In-process reference run: the whole fleet stepped with the same pure functions.

This is the oracle for the distributed runtime and the engine for fast sweeps. One step k at
t_k = k dt follows the lockstep protocol of the fleet:

1. world: control points alpha_k from the poses, sensing (robot frame) for every robot;
2. agents: each computes alpha_v = alpha - z, reads its neighbours' alpha_v (step k) and
   alpha_dot (step k-1 when `delayed`; exchange rounds until settled when `exact`), runs the
   law and maps alpha_dot to (v, omega);
3. world: saturates the commands and integrates every unicycle exactly over dt.

Arrays recorded at step k describe the state before integration; a run of T steps records T rows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from agent import control_law as law
from agent.reference import evaluate as reference_at
from protocol.scenario import Scenario
from world import kinematics, sensing


@dataclass(frozen=True)
class Trajectory:
    t: np.ndarray
    """[T] s"""
    robots: tuple[str, ...]
    pose: np.ndarray
    """[T,N,3] wheel-axis centre x, y [m], heading [rad]"""
    alpha: np.ndarray
    """[T,N,2] control points [m]"""
    alpha_v: np.ndarray
    """[T,N,2] virtual agents [m]"""
    alpha_dot: np.ndarray
    """[T,N,2] commanded control-point velocities [m/s]"""
    cmd: np.ndarray
    """[T,N,2] commanded (v [m/s], omega [rad/s]) before actuator limits"""
    h: np.ndarray
    """[T,N] transition value used for the command"""
    clearance: np.ndarray
    """[T,N] ground-truth distance to the most urgent obstacle or robot minus its sigma [m]"""
    reference: np.ndarray
    """[T,2] m(t_k) [m]"""
    exact_rounds: np.ndarray
    """[T] exchange rounds used (1 with delayed neighbour velocities)"""
    wall_s: float
    """Wall-clock time spent stepping [s]"""

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of `trajectory.npz`."""
        return {"t": self.t, "robots": np.array(self.robots), "pose": self.pose,
                "alpha": self.alpha, "alpha_v": self.alpha_v, "alpha_dot": self.alpha_dot,
                "cmd": self.cmd, "h": self.h, "clearance": self.clearance,
                "reference": self.reference, "exact_rounds": self.exact_rounds}


@dataclass(frozen=True)
class NeighbourTable:
    """Neighbour slots per robot, padded to the largest degree with weight 0 pointing at itself
    (so padding contributes exact zeros). Slot order is the scenario's robot order."""

    index: np.ndarray
    """[N,S] int"""
    weight: np.ndarray
    """[N,S]"""

    @classmethod
    def from_scenario(cls, s: Scenario) -> "NeighbourTable":
        ids = s.robot_ids
        lists = [s.neighbours(r) for r in ids]
        width = max(1, max(len(nb) for nb in lists))
        index = np.tile(np.arange(len(ids))[:, None], (1, width))
        weight = np.zeros((len(ids), width))
        for i, nb in enumerate(lists):
            for slot, (other, w) in enumerate(nb):
                index[i, slot] = ids.index(other)
                weight[i, slot] = w
        return cls(index, weight)


def simulate(s: Scenario) -> Trajectory:
    n, steps = len(s.robots), s.steps
    params = law.LawParams.from_scenario(s)
    table = NeighbourTable.from_scenario(s)
    field = sensing.ObstacleField.from_scenario(s)
    is_leader = np.array([r == s.leader for r in s.robot_ids])
    z = np.array([r.z for r in s.robots], dtype=float)
    follower = ~is_leader
    exact = s.controller.neighbour_velocity == "exact"
    range_finder = s.sensing.mode == "range_finder"
    rng = np.random.default_rng(s.sensing.seed)
    d, dt = s.control_point_distance, s.dt

    out_pose = np.empty((steps, n, 3))
    out_alpha = np.empty((steps, n, 2))
    out_alpha_v = np.empty((steps, n, 2))
    out_alpha_dot = np.empty((steps, n, 2))
    out_cmd = np.empty((steps, n, 2))
    out_h = np.empty((steps, n))
    out_clearance = np.empty((steps, n))
    out_reference = np.empty((steps, 2))
    out_rounds = np.ones(steps, dtype=np.int64)

    pose = np.array([r.pose for r in s.robots], dtype=float)
    alpha_dot_prev = np.zeros((n, 2))
    tau = np.zeros(n)
    started = time.perf_counter()
    for k in range(steps):
        m_t, m_dot_t = reference_at(s.reference, k * dt)
        m, m_dot = np.array(m_t), np.array(m_dot_t)
        alpha, c, sn = law.control_point(pose, d)
        truth = sensing.nearest_obstacle(field, alpha, c, sn, s.robot_security_distance)
        if range_finder:
            sensed = sensing.range_scan(field, alpha, pose[:, 2], pose[:, :2], s.robot_radius,
                                        s.robot_security_distance, s.sensing.beams,
                                        s.sensing.max_range, s.sensing.noise_std, rng)
        else:
            sensed = truth
        reading = law.ObstacleReading(law.reading_to_world(sensed.offset_robot, c, sn),
                                      sensed.inside, sensed.sigma, sensed.valid)
        alpha_v = alpha - z
        nbr_alpha_v = alpha_v[table.index]
        alpha_dot_r, r_dot = law.formation_velocity(
            alpha, alpha_v, nbr_alpha_v, alpha_dot_prev[table.index], table.weight, is_leader,
            m, m_dot, params)
        result = law.combine_with_avoidance(alpha_dot_r, r_dot, reading, tau, params)
        if exact:
            rounds = 1
            while rounds < s.controller.exact_max_rounds:
                alpha_dot_r, r_dot = law.formation_velocity(
                    alpha, alpha_v, nbr_alpha_v, result.alpha_dot[table.index], table.weight,
                    is_leader, m, m_dot, params)
                new = law.combine_with_avoidance(alpha_dot_r, r_dot, reading, tau, params)
                change = np.max(np.abs(new.alpha_dot[follower] - result.alpha_dot[follower]),
                                initial=0.0)
                result = new
                rounds += 1
                if change <= s.controller.exact_tolerance:
                    break
            out_rounds[k] = rounds
        v, omega = law.to_unicycle(result.alpha_dot, c, sn, d)

        out_pose[k] = pose
        out_alpha[k] = alpha
        out_alpha_v[k] = alpha_v
        out_alpha_dot[k] = result.alpha_dot
        out_cmd[k, :, 0] = v
        out_cmd[k, :, 1] = omega
        out_h[k] = result.h
        out_clearance[k] = truth.clearance
        out_reference[k] = m

        tau = result.tau
        alpha_dot_prev = result.alpha_dot
        v, omega = kinematics.saturate(v, omega, s.limits.v_max, s.limits.omega_max)
        pose = kinematics.integrate(pose, v, omega, dt)
    wall = time.perf_counter() - started
    return Trajectory(np.arange(steps) * dt, s.robot_ids, out_pose, out_alpha, out_alpha_v,
                      out_alpha_dot, out_cmd, out_h, out_clearance, out_reference, out_rounds,
                      wall)
