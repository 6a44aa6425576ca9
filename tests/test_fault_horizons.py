"""Each fault model declares how far back a lockstep receiver must look (`horizon_steps`), and
the schedule takes the largest: adding a fault needs no formula in the schedule."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import pytest

from conftest import raw_config
from faults import base
from faults.base import DELIVER, Delivery, Link, make, register
from faults.schedule import FaultSchedule
from faults.spec import FaultSpec
from protocol.scenario.parse import parse_scenario


@dataclass(frozen=True)
class Plan:
    """The part of a scenario the schedule reads (`faults.spec.FaultPlan`)."""

    dt: float
    seed: int
    faults: tuple[FaultSpec, ...]


def _formula_before(model: str, params: dict, dt: float) -> int:
    """The horizons `FaultSchedule.from_scenario` computed per model before the models declared
    their own."""
    if model == "latency":
        return math.ceil((params.get("latency_ms", 0.0) + params.get("jitter_ms", 0.0))
                         / 1000.0 / dt) + 1
    if model == "reordering":
        return int(params.get("hold_steps", 2))
    if model == "bandwidth" and params.get("mode") == "delay":   # new since; its own formula
        return math.ceil(params.get("max_delay_ms", 1000.0) / 1000.0 / dt) + 1
    return 0


CASES = [("noop", {}), ("loss", {"probability": 0.2}), ("bursty_loss", {}),
         ("duplication", {"probability": 0.5}), ("partition", {"groups": [["r1"], ["r2"]]}),
         ("stale_velocity", {"steps": 3}), ("corruption", {"probability": 0.1}),
         ("sensor", {"noise_std_m": 0.01}), ("latency", {}), ("latency", {"latency_ms": 40}),
         ("latency", {"latency_ms": 50.0, "jitter_ms": 25.0}), ("latency", {"jitter_ms": 7}),
         ("reordering", {}), ("reordering", {"hold_steps": 5}), ("reordering", {"hold_steps": 0}),
         ("bandwidth", {}), ("bandwidth", {"mode": "delay"}),
         ("bandwidth", {"mode": "delay", "max_delay_ms": 120.0})]


def test_every_shipped_model_is_covered() -> None:
    assert {model for model, _ in CASES} == set(base.REGISTRY)


@pytest.mark.parametrize("dt", [0.025, 0.01, 0.1, 0.0333])
@pytest.mark.parametrize("model, params", CASES)
def test_each_shipped_horizon_equals_the_formula_it_had(model: str, params: dict,
                                                        dt: float) -> None:
    assert make(model, **params).horizon_steps(dt) == _formula_before(model, params, dt)
    spec = FaultSpec(model, tuple(sorted(params.items())))
    assert FaultSchedule.from_scenario(Plan(dt, 0, (spec,)), lambda link: 100).horizon == \
        _formula_before(model, params, dt)


def test_a_parsed_scenario_gets_the_largest_horizon_of_its_faults() -> None:
    raw = {**raw_config("paper-3-line"), "dt": 0.02, "faults": [
        {"model": "latency", "latency_ms": 60, "jitter_ms": 20},      # ceil(80 / 20) + 1 = 5
        {"model": "reordering", "hold_steps": 3},
        {"model": "loss", "probability": 0.1}]}
    assert FaultSchedule.from_scenario(parse_scenario(raw)).horizon == 5


@pytest.fixture
def registry(monkeypatch):
    """A registry of its own, so a toy model registered here is gone after the test."""
    monkeypatch.setattr(base, "REGISTRY", dict(base.REGISTRY))
    return base.REGISTRY


def test_a_new_model_declares_its_horizon_and_the_schedule_uses_it(registry) -> None:
    @register
    @dataclass(frozen=True)
    class Courier:
        """A toy fault: every message comes `days` steps late."""

        name: ClassVar[str] = "courier"
        days: int = 1
        seed: int = 0

        def decide(self, link: Link, seq: int, step: int) -> Delivery:
            return Delivery(delay_steps=self.days)

        def horizon_steps(self, dt: float) -> int:
            return self.days

    plan = Plan(0.025, 0, (FaultSpec("courier", (("days", 7),)),
                           FaultSpec("reordering", (("hold_steps", 2),))))
    schedule = FaultSchedule.from_scenario(plan)
    assert schedule.horizon == 7
    assert schedule.decide(Link("state", "r1", "r2"), 3).delay_steps == 7


def test_a_model_without_a_horizon_is_refused(registry) -> None:
    with pytest.raises(TypeError, match="'mute' declares no horizon_steps"):
        @register
        @dataclass(frozen=True)
        class Mute:
            name: ClassVar[str] = "mute"
            seed: int = 0

            def decide(self, link: Link, seq: int, step: int) -> Delivery:
                return DELIVER
    assert "mute" not in registry
