"""Delay margins of the followers' consensus: the graph's matrices and the linearised law.

Pure functions of a `Scenario` (no run, no I/O): the weighted Laplacian L of the communication
graph, the grounded Laplacian L + diag(gamma/k at the leader) (the leader is pinned to m(t)
with gain gamma), their largest eigenvalue, the continuous-time margin
tau* = pi / (2 k lambda_max) of Olfati-Saber & Murray (2004) for x' = -k L x(t - tau), and the
exact discrete-time margin, in steps, of the law as `model.law` runs it.

The linearised law (docs/decisions.md D10). Away from obstacles (h = 0) the law is linear in the
virtual agents, and x and y obey the same scalar equations, so one coordinate per robot is
enough. With x_i the deviation of robot i's virtual agent from its target, u_i its commanded
velocity, a_ij the weights, d_i = sum_j a_ij, c = k and a robot's held copy y_j, v_j of
neighbour j's state and velocity:

    follower:  u_i[k] = (1/d_i) sum_j a_ij (v_j - c (x_i[k] - y_j))                 (33)
    leader:    u_l[k] = -gamma x_l[k] - c sum_j a_lj (x_l[k] - y_j)                  (32)
    robot:     x_i[k+1] = x_i[k] + dt u_i[k - D_cmd]

with y_j = x_j[k - D_state] and v_j = u_j[k - D_state - 1 - S] (the paper's one-step-old
velocity, `S` steps older under stale velocity). The three delays are what the lab's faults do:
latency on state links (D_state), stale velocity (S) and latency on command links (D_cmd, the
only one that delays a robot's own state as much as its neighbours'). The closed loop is
xi[k+1] = A xi[k] over the stacked history xi; it is stable iff the spectral radius of the
companion matrix A is below 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from protocol.scenario.spec import Scenario

DelayModel = Literal["state", "stale_velocity", "cmd"]
"""Which delay is swept: latency on state links (neighbours' states and velocities, the
robot's own fresh), stale neighbour velocity, latency on command links (all of a robot's inputs
equally old: Olfati-Saber & Murray's case)."""

MODELS: tuple[DelayModel, ...] = ("state", "stale_velocity", "cmd")

PREDICT_MAX_ROBOTS = 1000
"""`predict` takes dense eigenvalues of N x N matrices: up to this many robots."""

UNSTABLE_TOLERANCE = 1e-9
"""A spectral radius above 1 + this is unstable (below: numerically on or inside the circle)."""


def laplacian(s: Scenario) -> np.ndarray:
    """[N,N] weighted Laplacian L = D - A of the communication graph, in robot order."""
    n = len(s.robots)
    adjacency = np.zeros((n, n))
    for e in s.edges:
        i, j = s.index_of(e.a), s.index_of(e.b)
        adjacency[i, j] = adjacency[j, i] = e.weight
    return np.diag(adjacency.sum(axis=1)) - adjacency


def grounded_laplacian(s: Scenario) -> np.ndarray:
    """[N,N] L + diag(p): the leader pinned to m(t) with p = gamma / k (the leader's tracking
    term in units of the consensus gain), every follower with 0."""
    pinned = laplacian(s)
    leader = s.index_of(s.leader)
    pinned[leader, leader] += s.gains.gamma / s.gains.k
    return pinned


def lambda_max(matrix: np.ndarray) -> float:
    """The largest eigenvalue of a symmetric matrix."""
    return float(np.linalg.eigvalsh(matrix)[-1])


def continuous_margin_s(k: float, lam_max: float) -> float:
    """tau* = pi / (2 k lambda_max) [s]: x' = -k L x(t - tau), every state delayed by tau,
    converges iff tau < tau* (Olfati-Saber & Murray 2004, Theorem 10)."""
    return math.pi / (2.0 * k * lam_max)


def follower_averaging(s: Scenario) -> np.ndarray:
    """[F,F] P = D_F^-1 A_FF over the followers (robot order, leader left out): what (33)
    averages of the followers' own velocities. Its spectral radius is below 1 on a connected
    graph (the leader's row is missing) and decides the state-latency case."""
    lap = laplacian(s)
    adjacency = np.diag(np.diag(lap)) - lap
    keep = [i for i in range(len(s.robots)) if i != s.index_of(s.leader)]
    degree = np.diag(lap)[keep]
    return adjacency[np.ix_(keep, keep)] / degree[:, None]


def averaging_radius(s: Scenario) -> float:
    """rho(P) of `follower_averaging`: P = D_F^-1 A_FF is similar to the symmetric
    D_F^-1/2 A_FF D_F^-1/2, whose eigenvalues are real."""
    if len(s.robots) < 2:
        return 0.0
    lap = laplacian(s)
    keep = [i for i in range(len(s.robots)) if i != s.index_of(s.leader)]
    root = 1.0 / np.sqrt(np.diag(lap)[keep])
    symmetric = -lap[np.ix_(keep, keep)] * root[:, None] * root[None, :]
    np.fill_diagonal(symmetric, 0.0)
    return float(np.max(np.abs(np.linalg.eigvalsh(symmetric))))


def delay_independent_bound(k: float, dt: float) -> float:
    """(2 - k dt) / (2 + k dt): with the leader held at its target, latency on state links
    cannot destabilise any follower mode mu of P with |mu| below this, at any delay (D10)."""
    a = k * dt
    return (2.0 - a) / (2.0 + a)


@dataclass(frozen=True)
class LinearLaw:
    """The linearised law of one scenario (module docstring)."""

    adjacency: np.ndarray
    """[N,N] a_ij"""
    leader: int
    gamma: float
    """[1/s]"""
    k: float
    """[1/s]"""
    dt: float
    """[s]"""

    @classmethod
    def from_scenario(cls, s: Scenario) -> "LinearLaw":
        lap = laplacian(s)
        return cls(np.diag(np.diag(lap)) - lap, s.index_of(s.leader), s.gains.gamma,
                   s.gains.k, s.dt)

    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K_own, K_state, K_vel), [N,N] each: u[k] = K_own x[k] + K_state y + K_vel v."""
        n, c, a = self.adjacency.shape[0], self.k, self.adjacency
        degree = a.sum(axis=1)
        k_own = -c * np.eye(n)
        k_state = c * a / degree[:, None]
        k_vel = a / degree[:, None]
        lead = self.leader
        k_own[lead, lead] = -self.gamma - c * degree[lead]
        k_state[lead] = c * a[lead]
        k_vel[lead] = 0.0
        return k_own, k_state, k_vel


def companion(law: LinearLaw, state_steps: int = 0, stale_steps: int = 0, cmd_steps: int = 0
              ) -> np.ndarray:
    """The closed loop's matrix A, xi[k+1] = A xi[k], for the three delays in steps.

    xi[k] = (x[k], x[k-1], ..., x[k-D_state], u[k-1], ..., u[k-M]), M = max(D_state + 1 + S,
    D_cmd): blocks of N. Size N (D_state + 1 + M)."""
    if min(state_steps, stale_steps, cmd_steps) < 0:
        raise ValueError("delays must be >= 0 steps")
    n = law.adjacency.shape[0]
    k_own, k_state, k_vel = law.gains()
    lag_u = state_steps + 1 + stale_steps
    memory = max(lag_u, cmd_steps)
    size = n * (state_steps + 1 + memory)

    def x_block(lag: int) -> slice:
        return slice(n * lag, n * (lag + 1))

    def u_block(lag: int) -> slice:        # u[k - lag], lag >= 1
        start = n * (state_steps + lag)
        return slice(start, start + n)

    # u[k] as a row block over xi[k]
    u_now = np.zeros((n, size))
    u_now[:, x_block(0)] += k_own
    u_now[:, x_block(state_steps)] += k_state
    u_now[:, u_block(lag_u)] += k_vel
    a = np.zeros((size, size))
    a[x_block(0), x_block(0)] = np.eye(n)
    if cmd_steps == 0:
        a[x_block(0)] += law.dt * u_now
    else:
        a[x_block(0), u_block(cmd_steps)] += law.dt * np.eye(n)
    for lag in range(1, state_steps + 1):
        a[x_block(lag), x_block(lag - 1)] = np.eye(n)
    a[u_block(1)] = u_now
    for lag in range(2, memory + 1):
        a[u_block(lag), u_block(lag - 1)] = np.eye(n)
    return a


def spectral_radius(matrix: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def _delays(model: DelayModel, steps: int) -> dict[str, int]:
    return {"state": {"state_steps": steps}, "stale_velocity": {"stale_steps": steps},
            "cmd": {"cmd_steps": steps}}[model]


def radius_at(law: LinearLaw, model: DelayModel, steps: int) -> float:
    """Spectral radius of the closed loop with `steps` of the model's delay."""
    return spectral_radius(companion(law, **_delays(model, steps)))


def discrete_margin_steps(law: LinearLaw, model: DelayModel, max_steps: int) -> int | None:
    """The smallest delay in steps (0..max_steps) at which the linearised law is unstable,
    None if it is stable at every one of them. Doubling, then bisection between the last stable
    and the first unstable delay: exact where stability is lost once and not regained as the
    delay grows (`tests/test_theory.py` checks it against the scan on small cases)."""
    if radius_at(law, model, 0) > 1.0 + UNSTABLE_TOLERANCE:
        return 0
    stable, probe = 0, 1
    while True:
        probe = min(probe, max_steps)
        if radius_at(law, model, probe) > 1.0 + UNSTABLE_TOLERANCE:
            break
        if probe == max_steps:
            return None
        stable, probe = probe, probe * 2
    unstable = probe
    while unstable - stable > 1:
        middle = (stable + unstable) // 2
        if radius_at(law, model, middle) > 1.0 + UNSTABLE_TOLERANCE:
            unstable = middle
        else:
            stable = middle
    return unstable


def scalar_companion(gain: float, steps: int) -> np.ndarray:
    """x[k+1] = x[k] - gain x[k - steps]: the companion matrix over (x[k], ..., x[k-steps])."""
    a = np.zeros((steps + 1, steps + 1))
    a[0, 0] += 1.0
    a[0, steps] -= gain
    for lag in range(1, steps + 1):
        a[lag, lag - 1] = 1.0
    return a


def scalar_gain_margin(steps: int) -> float:
    """The gain at which x[k+1] = x[k] - a x[k - d] loses stability: 2 sin(pi / (2 (2d + 1)))."""
    return 2.0 * math.sin(math.pi / (2.0 * (2 * steps + 1)))


def scalar_margin_steps(gain: float) -> int:
    """The smallest d at which x[k+1] = x[k] - gain x[k - d] is unstable (`scalar_gain_margin`
    falls below the gain)."""
    if gain >= 2.0:
        return 0
    # 2 sin(pi / (2 (2d + 1))) < gain  <=>  2d + 1 > pi / (2 asin(gain / 2))
    return math.floor((math.pi / (2.0 * math.asin(gain / 2.0)) - 1.0) / 2.0) + 1


@dataclass(frozen=True)
class Prediction:
    """What the theory says of one scenario's graph and gains (docs/decisions.md D10)."""

    lambda_max: float
    """lambda_max(L)"""
    tau_star_s: float
    """pi / (2 k lambda_max(L)) [s]: x' = -k L x(t - tau)"""
    lambda_max_grounded: float
    """lambda_max(L + diag(gamma / k at the leader))"""
    tau_star_grounded_s: float
    """pi / (2 k lambda_max(L + diag(gamma/k))) [s]"""
    leader_steps: tuple[int, int]
    """The leader's own loop under command latency, x[k+1] = x[k] - g dt x[k - d], in steps:
    with g = gamma + k d_leader (followers still) and g = gamma (followers moving with it).
    A bracket of the law's margin seen on every case, not a bound (D10)."""
    averaging_radius: float
    """rho(D_F^-1 A_FF)"""
    averaging_bound: float
    """(2 - k dt) / (2 + k dt)"""
    dt: float

    @property
    def state_latency_independent(self) -> bool:
        """Latency on state links alone cannot destabilise the followers (D10)."""
        return self.averaging_radius < self.averaging_bound

    def line(self) -> str:
        """`fleet check`'s two lines."""
        def ms(seconds: float) -> str:
            return f"{seconds * 1000:.0f} ms ({seconds / self.dt:.0f} steps)"
        low, high = self.leader_steps
        state = ("stable at any latency" if self.state_latency_independent
                 else "expect it unstable within a step or two (exact: engine.theory)")
        relation = "<" if self.state_latency_independent else ">="
        return (f"delay margin (docs/decisions.md D10), latency on cmd links (own and "
                f"neighbours' states delayed): tau* = pi/(2 k lambda_max(L)) = "
                f"{ms(self.tau_star_s)} with lambda_max {self.lambda_max:.3g}, "
                f"{ms(self.tau_star_grounded_s)} grounded at the leader; this law's leader loop "
                f"{low}-{high} steps\n"
                f"  latency on state links delays neighbours only: rho(P) "
                f"{self.averaging_radius:.4f} {relation} {self.averaging_bound:.4f}: {state}")


def predict(s: Scenario) -> Prediction:
    """The prediction for `s` (graph, gains, dt): closed forms and eigenvalues of N x N
    symmetric matrices only, cheap enough for `fleet check` (up to `PREDICT_MAX_ROBOTS`)."""
    lap = laplacian(s)
    lam = lambda_max(lap)
    lam_g = lambda_max(grounded_laplacian(s))
    k, gamma, dt = s.gains.k, s.gains.gamma, s.dt
    degree = lap[s.index_of(s.leader), s.index_of(s.leader)]
    leader = (scalar_margin_steps((gamma + k * degree) * dt), scalar_margin_steps(gamma * dt))
    return Prediction(lam, continuous_margin_s(k, lam), lam_g, continuous_margin_s(k, lam_g),
                      leader, averaging_radius(s), delay_independent_bound(k, dt), dt)
