"""The pure control law against the paper's identities and closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from model import law
from model.laws import hard_switch, paper
import references
import references as transition

P = law.LawParams(gamma=1.0, lam=0.8, k=0.1, d=0.1, dt=0.025, transition_time=0.8)
rng = np.random.default_rng(7)


def command(adr_target=None, *, offset=(10.0, 10.0), sigma=0.6, inside=False, valid=True,
            tau=0.0, literal=False, release_paper=False, leader=True, theta=0.3,
            nbr=None, m=(0.0, 0.0), m_dot=(0.0, 0.0), alpha=(0.0, 0.0), z=(0.0, 0.0)):
    """robot_command with keyword defaults. For a leader with no neighbours, alpha = m and
    m_dot = adr_target make the formation velocity alpha_dot_r exactly adr_target."""
    if adr_target is not None:
        m, m_dot, alpha = alpha, adr_target, alpha
    nbr = nbr or ([], [], [], [], [])
    c, s = math.cos(theta), math.sin(theta)
    return paper.robot_command(*records(
        alpha[0], alpha[1], alpha[0] - z[0], alpha[1] - z[1], c, s, *nbr, len(nbr[0]), leader,
        m[0], m[1], m_dot[0], m_dot[1], offset[0], offset[1], inside, sigma, valid, tau, P.gamma,
        P.lam, P.k, P.d, P.ramp_rate, literal, release_paper))


def records(*flat):
    """The law's records from its inputs in one row: own (6), neighbours (5 lists and their
    count), reference (5), reading (5), the previous phase, gains (7)."""
    return (law.Own(*flat[:6]), law.Neighbours(*flat[6:12]), law.Reference(*flat[12:17]),
            law.Reading(*flat[17:22]), flat[22], law.Gains(*flat[23:30]))


def test_projector_identities() -> None:
    for _ in range(100):
        vec = rng.normal(size=2)
        j_o = (vec / np.linalg.norm(vec))[None, :]     # (22), 1x2
        j_o_pinv = j_o.T @ np.linalg.inv(j_o @ j_o.T)  # below (24)
        n_o = np.eye(2) - j_o_pinv @ j_o               # (14)
        assert_allclose(j_o @ j_o_pinv, [[1.0]], atol=1e-15)
        assert_allclose(n_o @ j_o.T, 0.0, atol=1e-15)
        assert_allclose(n_o @ n_o, n_o, atol=1e-15)
        assert_allclose(np.linalg.pinv(n_o), n_o, atol=1e-12)   # not I, as (52) says (D2)


def test_transition_endpoints_and_duration() -> None:
    assert transition.blend(0.0) == 0.0
    tau = 0.0
    for _ in range(round(P.transition_time / P.dt)):
        tau = transition.advance(tau, True, P.ramp_rate)
    assert transition.blend(tau) == pytest.approx(1.0, abs=1e-15)
    assert transition.blend(transition.advance(tau, True, P.ramp_rate)) == 1.0


def test_transition_is_continuous_when_reversed_mid_ramp() -> None:
    tau, values = 0.0, [0.0]
    for wanted in [True] * 13 + [False] * 5 + [True] * 40 + [False] * 50:
        tau = transition.advance(tau, wanted, P.ramp_rate)
        values.append(transition.blend(tau))
    # the largest change of h in one step is at mid-ramp: sin(pi tau) * pi/2 * dt/t_d
    assert np.abs(np.diff(values)).max() <= np.pi / 2 * P.ramp_rate + 1e-12
    assert values[-1] == 0.0 and max(values) == 1.0


def test_robot_command_uses_the_transition_module() -> None:
    offset = (0.0, -0.5)                          # inside sigma, obstacle below: n = (0, 1)
    tau = 0.0
    for wanted_velocity in [(0.0, -0.2)] * 10 + [(0.0, 0.2)] * 4 + [(0.0, -0.2)] * 30:
        out = command(wanted_velocity, offset=offset, tau=tau)
        wanted = wanted_velocity[1] < 0
        assert out[6] == wanted
        tau_expected = transition.advance(tau, wanted, P.ramp_rate)
        assert out[4] == tau_expected and out[5] == transition.blend(tau_expected)
        tau = out[4]


def test_formation_velocity_matches_32_and_33() -> None:
    nbr_v = rng.normal(size=(3, 2))
    nbr_dot = rng.normal(size=(3, 2))
    w = rng.uniform(0.5, 2.0, size=3)
    nbr = (list(nbr_v[:, 0]), list(nbr_v[:, 1]), list(nbr_dot[:, 0]), list(nbr_dot[:, 1]),
           list(w))
    alpha, z = np.array([0.4, -0.3]), np.array([0.2, 0.7])
    m, m_dot = np.array([0.3, -0.2]), np.array([0.1, 0.05])
    lead = command(nbr=nbr, m=tuple(m), m_dot=tuple(m_dot), alpha=tuple(alpha), z=tuple(z))
    follow = command(nbr=nbr, leader=False, alpha=tuple(alpha), z=tuple(z))
    alpha_v = alpha - z
    expected_lead = -P.gamma * (alpha - m) + m_dot - P.k * sum(
        w[j] * (alpha_v - nbr_v[j]) for j in range(3))
    expected_follow = sum(w[j] * (nbr_dot[j] - P.k * (alpha_v - nbr_v[j]))
                          for j in range(3)) / w.sum()
    assert_allclose(lead[:2], expected_lead, rtol=1e-14, atol=1e-15)
    assert_allclose(follow[:2], expected_follow, rtol=1e-14, atol=1e-15)


def test_h_zero_reproduces_formation_law_exactly() -> None:
    for _ in range(50):
        adr = tuple(rng.normal(size=2))
        far = tuple(rng.normal(size=2) * 10 + 20)
        out = command(adr, offset=far)
        assert out[5] == 0.0 and out[:2] == adr
        # inside sigma but the formation moves away: not wanted, h stays 0, exactly (32)
        offset = rng.normal(size=2)
        offset *= 0.3 / np.linalg.norm(offset)
        away = tuple(-offset / 0.3 * 0.5)
        out = command(away, offset=tuple(offset))
        assert not out[6] and out[:2] == away


def test_corrected_blend_at_h_zero_is_the_formation_law() -> None:
    """The corrected (42) itself, evaluated at h = 0, is alpha_dot_r to machine precision."""
    for _ in range(50):
        adr = rng.normal(size=2)
        n = rng.normal(size=2)
        n /= np.linalg.norm(n)
        e_prime = 0.0 * -P.lam + 1.0 * (n @ adr)
        blended = n * e_prime + (adr - n * (n @ adr))
        assert_allclose(blended, adr, rtol=0, atol=4 * np.finfo(float).eps * np.abs(adr).max())


def test_h_one_gives_exponential_avoidance_error() -> None:
    """At h = 1, n^T alpha_dot = e_o_dot = -lambda e_o whatever the formation asks (23), and
    the formation velocity survives in the null space of the obstacle task."""
    for _ in range(40):
        offset = rng.normal(size=2)
        rho = rng.uniform(0.2, 0.59)
        offset *= rho / np.linalg.norm(offset)
        n = -offset / rho
        adr = -n * rng.uniform(0.1, 1.0) + rng.normal(size=2) * 0.1
        out = command(tuple(adr), offset=tuple(offset), tau=1.0)
        assert out[5] == 1.0
        alpha_dot = np.array(out[:2])
        assert n @ alpha_dot == pytest.approx(-P.lam * (rho - 0.6), rel=1e-12, abs=1e-15)
        tangent = np.array([-n[1], n[0]])
        assert tangent @ alpha_dot == pytest.approx(tangent @ adr, abs=1e-14)


def test_inside_an_obstacle_pushes_out() -> None:
    out = command((0.0, 0.0), offset=(0.0, 0.2), inside=True, tau=1.0)   # way out is +y
    assert out[1] > 0 and out[0] == pytest.approx(0.0, abs=1e-15)


def test_literal_variant_jumps_by_n_dot_r_dot() -> None:
    """One step into the ramp h is tiny: the corrected law barely moves, the literal one jumps
    by about n (n^T r_dot) (D2, docs/decisions.md). A follower with one neighbour has r_dot = its
    neighbour's velocity."""
    nbr = ([0.0], [0.0], [0.1], [-0.25], [1.0])
    kwargs = dict(offset=(0.0, -0.5), nbr=nbr, leader=False, alpha=(0.0, 0.0), z=(0.0, 0.0))
    adr = command(offset=(9.0, 9.0), nbr=nbr, leader=False)[:2]
    cont = command(**kwargs)
    lit = command(literal=True, **kwargs)
    assert abs(cont[0] - adr[0]) + abs(cont[1] - adr[1]) < 0.01
    assert_allclose(np.subtract(lit[:2], adr), [0.0, 0.25], atol=0.01)


def test_release_rule() -> None:
    outward = (0.0, 0.3)                              # obstacle below, formation moves up
    assert not command(outward, offset=(0.0, -0.5))[6]
    assert command(outward, offset=(0.0, -0.5), release_paper=True)[6]


def test_unicycle_mapping_inverts_the_decoupling_matrix() -> None:
    for theta in rng.uniform(-np.pi, np.pi, 20):
        adr = tuple(rng.normal(size=2))
        out = command(adr, theta=theta)
        assert_allclose(np.array(references.decoupling_matrix(theta, P.d)) @ [out[2], out[3]], adr,
                        atol=1e-14)


@pytest.mark.parametrize("module", [paper, hard_switch])
def test_compiled_law_is_bit_identical_to_python(module) -> None:
    """What makes a robot process (Python) agree exactly with the reference run (numba)."""
    from engine import runner as rr
    spec = f"{module.__name__}:robot_command"
    compiled_law = rr._compiled_law(spec, law.load_law(spec))
    for _ in range(300):
        count = int(rng.integers(0, 4))
        nbr = [list(rng.normal(size=count)) for _ in range(4)] + [list(rng.uniform(0.5, 2, count))]
        theta = float(rng.uniform(-4, 4))
        c, s = math.cos(theta), math.sin(theta)
        args = (*rng.normal(size=4), c, s, *[np.array(a) for a in nbr], count,
                bool(rng.integers(0, 2)) or count == 0, *rng.normal(size=4),
                *rng.normal(size=2) * 0.5, bool(rng.integers(0, 2)), 0.6, bool(rng.integers(0, 5)),
                float(rng.uniform(0, 1)), 1.0, 0.8, 0.1, 0.1, 0.03125, bool(rng.integers(0, 2)),
                bool(rng.integers(0, 2)))
        py_args = [list(a) if isinstance(a, np.ndarray) else a for a in args]
        py_args = [float(a) if isinstance(a, np.floating) else a for a in py_args]
        assert module.robot_command(*records(*py_args)) == compiled_law(*records(*args))
        assert law.control_point(1.0, 2.0, theta, 0.1) == rr._control_point(1.0, 2.0, theta, 0.1)
