"""engine/theory.py against closed forms: Laplacian spectra, tau*, the scalar delayed system."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from engine import theory
from protocol.scenario.generators import GeneratorSpec, generate
from protocol.scenario.loading import load_scenario
from protocol.scenario.parse import parse_scenario
from protocol.scenario.spec import Scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def with_edges(n: int, edges: list[tuple[int, int]], gamma: float = 1.0, k: float = 0.1
               ) -> Scenario:
    """A generated n-robot scenario (ids r1..rn, leader r1) with the given graph and gains."""
    data = generate(GeneratorSpec("ring", n, spacing=1.5, degree=2, reference="still"))
    data["graph"] = {"edges": [[f"r{a + 1}", f"r{b + 1}"] for a, b in edges]}
    data["gains"] = {"gamma": gamma, "lambda": 0.8, "k": k}
    return parse_scenario(data, "test graph")


def ring(n: int) -> list[tuple[int, int]]:
    return [(i, (i + 1) % n) for i in range(n)]


def path(n: int) -> list[tuple[int, int]]:
    return [(i, i + 1) for i in range(n - 1)]


def complete(n: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


@pytest.mark.parametrize("n", [3, 5, 8, 12])
def test_laplacian_spectra_match_closed_forms(n: int) -> None:
    spectrum = np.linalg.eigvalsh(theory.laplacian(with_edges(n, ring(n))))
    assert_allclose(spectrum, np.sort(2 - 2 * np.cos(2 * np.pi * np.arange(n) / n)), atol=1e-12)
    spectrum = np.linalg.eigvalsh(theory.laplacian(with_edges(n, path(n))))
    assert_allclose(spectrum, np.sort(2 - 2 * np.cos(np.pi * np.arange(n) / n)), atol=1e-12)
    spectrum = np.linalg.eigvalsh(theory.laplacian(with_edges(n, complete(n))))
    assert_allclose(spectrum, [0.0] + [float(n)] * (n - 1), atol=1e-12)


def test_grounded_laplacian_adds_the_pin_at_the_leader_only() -> None:
    s = with_edges(4, ring(4), gamma=1.0, k=0.1)
    difference = theory.grounded_laplacian(s) - theory.laplacian(s)
    assert_allclose(difference, np.diag([10.0, 0.0, 0.0, 0.0]), atol=1e-12)


def test_tau_star_of_the_4_cycle() -> None:
    # lambda_max of C4 is 4: tau* = pi / (2 * 0.1 * 4) = 3.927 s
    lam = theory.lambda_max(theory.laplacian(with_edges(4, ring(4))))
    assert_allclose(lam, 4.0, atol=1e-12)
    assert_allclose(theory.continuous_margin_s(0.1, lam), math.pi / 0.8, rtol=1e-12)


@pytest.mark.parametrize("d", [1, 2, 3, 5, 8])
def test_scalar_delayed_system_loses_stability_at_the_known_gain(d: int) -> None:
    boundary = 2 * math.sin(math.pi / (2 * (2 * d + 1)))
    assert_allclose(theory.scalar_gain_margin(d), boundary, rtol=1e-15)
    below = theory.spectral_radius(theory.scalar_companion(boundary * 0.999, d))
    on = theory.spectral_radius(theory.scalar_companion(boundary, d))
    above = theory.spectral_radius(theory.scalar_companion(boundary * 1.001, d))
    assert below < 1.0 < above
    assert_allclose(on, 1.0, atol=1e-9)


@pytest.mark.parametrize("gain", [0.03, 0.1, 0.4, 0.9, 1.5])
def test_scalar_margin_steps_is_the_first_unstable_delay(gain: float) -> None:
    scan = next(d for d in range(200)
                if theory.spectral_radius(theory.scalar_companion(gain, d)) > 1.0 + 1e-12)
    assert theory.scalar_margin_steps(gain) == scan


def test_the_linear_law_without_delay_is_the_laws_step() -> None:
    # one step of the companion against (32)/(33) written out for a 3-robot path
    s = with_edges(3, path(3), gamma=1.0, k=0.5)
    law = theory.LinearLaw.from_scenario(s)
    x, u_prev = np.array([0.3, -0.2, 0.5]), np.array([0.1, 0.0, -0.4])
    c, dt = 0.5, s.dt
    u = np.array([-1.0 * x[0] - c * (x[0] - x[1]),
                  0.5 * (u_prev[0] + u_prev[2]) - c * 0.5 * ((x[1] - x[0]) + (x[1] - x[2])),
                  u_prev[1] - c * (x[2] - x[1])])
    xi = theory.companion(law) @ np.concatenate([x, u_prev])
    assert_allclose(xi, np.concatenate([x + dt * u, u]), atol=1e-15)


def test_bisected_margin_equals_the_scan() -> None:
    # a strongly pinned leader makes the command-latency margin short enough to scan
    s = with_edges(4, ring(4), gamma=4.0, k=0.5)
    law = theory.LinearLaw.from_scenario(s)
    scan = next(d for d in range(60) if theory.radius_at(law, "cmd", d) > 1.0 + 1e-9)
    assert theory.discrete_margin_steps(law, "cmd", 60) == scan
    # the common mode is the leader's pin: x[k+1] = x[k] - gamma dt x[k - d]
    assert scan == theory.scalar_margin_steps(4.0 * s.dt)


def test_state_latency_cannot_destabilise_below_the_bound() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", [])
    p = theory.predict(s)
    assert p.state_latency_independent
    law = theory.LinearLaw.from_scenario(s)
    for d in (0, 1, 3, 10, 40):
        assert theory.radius_at(law, "state", d) < 1.0


def test_a_long_chain_above_the_bound_fails_without_latency() -> None:
    # a 60-robot ring graph: rho(P) = cos(pi / 60) = 0.99863 > (2 - k dt)/(2 + k dt); the
    # followers form a path (bipartite), whose alternating mode -rho(P) the one-step-old
    # velocity already destabilises
    s = with_edges(60, ring(60), gamma=1.0, k=0.1)
    p = theory.predict(s)
    assert_allclose(p.averaging_radius, math.cos(math.pi / 60), rtol=1e-9)
    assert not p.state_latency_independent
    law = theory.LinearLaw.from_scenario(s)
    assert theory.discrete_margin_steps(law, "state", 4) == 0
    assert theory.radius_at(law, "state", 0) > 1.0 + 1e-4


def test_prediction_of_the_4_agent_case() -> None:
    p = theory.predict(load_scenario(CONFIGS / "paper-4-agents.yaml", []))
    assert_allclose(p.lambda_max, 4.0, atol=1e-12)
    assert_allclose(p.tau_star_s, math.pi / 0.8, rtol=1e-12)
    assert p.leader_steps == (theory.scalar_margin_steps(1.2 * 0.025), 63) == (52, 63)
    law = theory.LinearLaw.from_scenario(load_scenario(CONFIGS / "paper-4-agents.yaml", []))
    assert theory.discrete_margin_steps(law, "cmd", 256) == 63
    assert len(p.line().splitlines()) == 2


def _delay_bench():
    """bench/delay_margin.py as a module (its dataclass needs it in sys.modules)."""
    import importlib.util
    import sys
    name = "bench_delay_margin"
    if name in sys.modules:
        return sys.modules[name]
    path = CONFIGS.parent / "bench" / "delay_margin.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_the_simulated_4_agent_case_fails_at_the_predicted_command_latency() -> None:
    """bench/delay_margin.py's measurement, two runs around the exact margin of 63 steps: the
    in-process engine converges at 61 steps of command latency and diverges at 65."""
    bench = _delay_bench()
    data = bench.measuring(load_scenario(CONFIGS / "paper-4-agents.yaml", []), 120.0, 0.01)
    assert not bench.fails(data, "cmd", 61)
    assert bench.fails(data, "cmd", 65)
