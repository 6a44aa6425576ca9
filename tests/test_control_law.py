"""The pure control law against the paper's identities and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from agent import control_law as law
from agent import transition

P = law.LawParams(gamma=1.0, lam=0.8, k=0.1, d=0.1, dt=0.025, transition_time=0.8)
rng = np.random.default_rng(7)


def _reading(offset, sigma=0.6, inside=False, valid=True):
    offset = np.atleast_2d(np.asarray(offset, float))
    b = offset.shape[0]
    return law.ObstacleReading(offset, np.full(b, inside), np.full(b, sigma), np.full(b, valid))


def test_projector_identities() -> None:
    for _ in range(100):
        vec = rng.normal(size=2)
        rho = np.linalg.norm(vec)
        j_o = (vec / rho)[None, :]                     # (22), 1x2
        j_o_pinv = j_o.T @ np.linalg.inv(j_o @ j_o.T)  # below (24)
        n_o = np.eye(2) - j_o_pinv @ j_o               # (14)
        assert_allclose(j_o @ j_o_pinv, [[1.0]], atol=1e-15)
        assert_allclose(n_o @ j_o.T, 0.0, atol=1e-15)
        assert_allclose(n_o @ n_o, n_o, atol=1e-15)
        assert_allclose(np.linalg.pinv(n_o), n_o, atol=1e-12)   # PAPER-NOTES 2 on (52)


def test_transition_endpoints_and_duration() -> None:
    tau = np.zeros(1)
    assert transition.blend(tau)[0] == 0.0
    steps = round(P.transition_time / P.dt)
    for _ in range(steps):
        tau = transition.advance(tau, np.array([True]), P.dt, P.transition_time)
    assert transition.blend(tau)[0] == pytest.approx(1.0, abs=1e-15)
    # staying wanted keeps h at 1; the value never leaves [0, 1]
    tau = transition.advance(tau, np.array([True]), P.dt, P.transition_time)
    assert transition.blend(tau)[0] == 1.0


def test_transition_is_continuous_when_reversed_mid_ramp() -> None:
    tau = np.zeros(1)
    values = [0.0]
    wanted_pattern = [True] * 13 + [False] * 5 + [True] * 40 + [False] * 50
    for wanted in wanted_pattern:
        tau = transition.advance(tau, np.array([wanted]), P.dt, P.transition_time)
        values.append(float(transition.blend(tau)[0]))
    steps = np.abs(np.diff(values))
    # the largest change of h in one step is at mid-ramp: sin(pi tau) * pi/2 * dt/t_d
    assert steps.max() <= np.pi / 2 * P.dt / P.transition_time + 1e-12
    assert values[-1] == 0.0 and max(values) == 1.0


def _formation_inputs(b: int):
    alpha = rng.normal(size=(b, 2))
    z = rng.normal(size=(b, 2))
    alpha_v = alpha - z
    s = 3
    nbr_v = rng.normal(size=(b, s, 2))
    nbr_dot = rng.normal(size=(b, s, 2))
    w = rng.uniform(0.5, 2.0, size=(b, s))
    return alpha, alpha_v, nbr_v, nbr_dot, w


def test_formation_velocity_matches_32_and_33() -> None:
    alpha, alpha_v, nbr_v, nbr_dot, w = _formation_inputs(2)
    is_leader = np.array([True, False])
    m, m_dot = np.array([0.3, -0.2]), np.array([0.1, 0.05])
    adr, r_dot = law.formation_velocity(alpha, alpha_v, nbr_v, nbr_dot, w, is_leader, m, m_dot, P)
    lead = -P.gamma * (alpha[0] - m) + m_dot - P.k * sum(
        w[0, j] * (alpha_v[0] - nbr_v[0, j]) for j in range(3))
    follow = sum(w[1, j] * (nbr_dot[1, j] - P.k * (alpha_v[1] - nbr_v[1, j]))
                 for j in range(3)) / w[1].sum()
    assert_allclose(adr[0], lead, rtol=1e-14, atol=1e-15)
    assert_allclose(adr[1], follow, rtol=1e-14, atol=1e-15)
    assert_allclose(r_dot[0], m_dot)
    assert_allclose(r_dot[1], (w[1, :, None] * nbr_dot[1]).sum(0) / w[1].sum(), rtol=1e-14)


def test_h_zero_reproduces_formation_law() -> None:
    """Obstacle sensed but far (not wanted, tau = 0) and also the blend evaluated at h = 0."""
    b = 50
    adr = rng.normal(size=(b, 2))
    r_dot = rng.normal(size=(b, 2))
    far = _reading(rng.normal(size=(b, 2)) * 10 + 20, sigma=0.6)
    result = law.combine_with_avoidance(adr, r_dot, far, np.zeros(b), P)
    assert np.all(result.h == 0.0)
    assert np.array_equal(result.alpha_dot, adr)
    # Inside sigma but moving away: wanted is False, h stays 0 -> exactly (32)/(33).
    offset = rng.normal(size=(b, 2))
    offset *= (0.3 / np.linalg.norm(offset, axis=1))[:, None]
    away = -offset / 0.3 * 0.5                       # velocity pointing away from the obstacle
    result = law.combine_with_avoidance(away, r_dot, _reading(offset), np.zeros(b), P)
    assert not result.wanted.any() and np.array_equal(result.alpha_dot, away)
    # The corrected blend itself at h = 0 equals alpha_dot_r to machine precision.
    n = -offset / np.linalg.norm(offset, axis=1, keepdims=True)
    n_dot_r = (n * adr).sum(1, keepdims=True)
    blended = n * n_dot_r + (adr - n * n_dot_r)
    assert_allclose(blended, adr, rtol=0, atol=4 * np.finfo(float).eps * np.abs(adr).max())


def test_h_one_gives_exponential_avoidance_error() -> None:
    """At h = 1, n^T alpha_dot = e_o_dot = -lambda e_o whatever the formation asks (23)."""
    b = 40
    offset = rng.normal(size=(b, 2))
    rho = rng.uniform(0.2, 0.59, size=b)
    offset *= (rho / np.linalg.norm(offset, axis=1))[:, None]
    n = -offset / rho[:, None]
    adr = -n * rng.uniform(0.1, 1.0, size=(b, 1)) + rng.normal(size=(b, 2)) * 0.1
    result = law.combine_with_avoidance(adr, np.zeros((b, 2)), _reading(offset), np.ones(b), P)
    assert np.all(result.h == 1.0)
    e_o = rho - 0.6
    assert_allclose((n * result.alpha_dot).sum(1), -P.lam * e_o, rtol=1e-12, atol=1e-15)
    # the lower-priority formation velocity survives in the null space of the obstacle task
    tangent = np.stack([-n[:, 1], n[:, 0]], axis=1)
    assert_allclose((tangent * result.alpha_dot).sum(1), (tangent * adr).sum(1), atol=1e-14)


def test_literal_variant_jumps_by_n_dot_r_dot() -> None:
    offset = np.array([[0.0, -0.5]])                  # obstacle below, n = (0, 1)
    adr = np.array([[0.2, -0.3]])                     # inward: wanted
    r_dot = np.array([[0.1, -0.25]])
    p_lit = law.LawParams(**{**P.__dict__, "literal_transition": True})
    lit = law.combine_with_avoidance(adr, r_dot, _reading(offset), np.zeros(1), p_lit)
    cont = law.combine_with_avoidance(adr, r_dot, _reading(offset), np.zeros(1), P)
    # one step into the ramp h is tiny: the corrected law barely moves, the literal one jumps by
    # about n (n^T r_dot) (PAPER-NOTES 2)
    assert np.abs(cont.alpha_dot - adr).max() < 0.01
    assert_allclose(lit.alpha_dot - adr, [[0.0, 0.25]], atol=0.01)


def test_release_rule() -> None:
    offset = np.array([[0.0, -0.5]])                  # inside sigma = 0.6
    outward = np.array([[0.0, 0.3]])
    p_paper = law.LawParams(**{**P.__dict__, "release_paper": True})
    assert not law.combine_with_avoidance(outward, outward, _reading(offset), np.zeros(1), P).wanted[0]
    assert law.combine_with_avoidance(outward, outward, _reading(offset), np.zeros(1), p_paper).wanted[0]


def test_unicycle_mapping_inverts_the_decoupling_matrix() -> None:
    for theta in rng.uniform(-np.pi, np.pi, 20):
        alpha_dot = rng.normal(size=(1, 2))
        v, w = law.to_unicycle(alpha_dot, np.cos([theta]), np.sin([theta]), P.d)
        assert_allclose(law.decoupling_matrix(theta, P.d) @ [v[0], w[0]], alpha_dot[0], atol=1e-14)


def test_batch_of_one_is_bit_identical_to_the_batch() -> None:
    """What makes a robot process agree with the vectorised reference run exactly."""
    b = 12
    alpha, alpha_v, nbr_v, nbr_dot, w = _formation_inputs(b)
    w[:, 2] = np.where(np.arange(b) % 2 == 0, 0.0, w[:, 2])      # padded slots
    nbr_v[:, 2] = np.where((np.arange(b) % 2 == 0)[:, None], alpha_v, nbr_v[:, 2])
    is_leader = np.arange(b) == 3
    m, m_dot = np.array([1.0, 2.0]), np.array([0.1, -0.2])
    offsets = rng.normal(size=(b, 2)) * 0.5
    reading = _reading(offsets)
    tau = rng.uniform(0, 1, b)
    adr, r_dot = law.formation_velocity(alpha, alpha_v, nbr_v, nbr_dot, w, is_leader, m, m_dot, P)
    full = law.combine_with_avoidance(adr, r_dot, reading, tau, P)
    for i in range(b):
        slots = 2 if i % 2 == 0 else 3                            # the agent's own slot count
        a1, r1 = law.formation_velocity(alpha[i:i + 1], alpha_v[i:i + 1], nbr_v[i:i + 1, :slots],
                                        nbr_dot[i:i + 1, :slots], w[i:i + 1, :slots],
                                        is_leader[i:i + 1], m, m_dot, P)
        one = law.combine_with_avoidance(a1, r1, _reading(offsets[i:i + 1]), tau[i:i + 1], P)
        assert np.array_equal(one.alpha_dot[0], full.alpha_dot[i])
        assert one.h[0] == full.h[i] and one.tau[0] == full.tau[i]
