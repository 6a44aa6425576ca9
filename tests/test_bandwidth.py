"""The bandwidth cap (faults/bandwidth.py): a token bucket per link that sees each message's
size and its own past decisions. Against the bucket's closed forms, alike in any order of
asking, and in a fleet equal to the in-process engine (lockstep) or under way (realtime)."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np
import pytest

from conftest import CONFIGS
from engine.runner import simulate
from faults.base import Link
from faults.schedule import FaultSchedule
from faults.spec import FaultSpec
from orchestrator.run.fleet_run import run_fleet
from protocol.rules.sizes import message_size
from protocol.scenario.errors import ScenarioError
from protocol.scenario.loading import load_scenario

DT = 1 / 32
"""A step whose refills are exact in binary floating point (the closed forms compare counts)."""
LINK = Link("state", "r1", "r2")


@dataclass(frozen=True)
class Plan:
    dt: float
    seed: int
    faults: tuple[FaultSpec, ...]


def _schedule(size: int, start: float = 0.0, **params) -> FaultSchedule:
    spec = FaultSpec("bandwidth", tuple(sorted(params.items())), kinds=("state",), start=start)
    return FaultSchedule.from_scenario(Plan(DT, 0, (spec,)), lambda link: size)


def test_a_policer_passes_the_burst_then_the_rate() -> None:
    """Drop mode, one 125-byte message a step (4000 B/s) into 1000 B/s with a 500-byte
    bucket, full at the start: by step k it has passed min(k + 1, floor((500 + 1000 k dt) /
    125)) messages (the burst, then what the rate refills), the closed form of a policer that
    is never idle long enough to fill up again."""
    size, rate, burst = 125, 1000.0, 500.0
    schedule = _schedule(size, bytes_per_s=rate, burst_bytes=burst)
    passed = np.cumsum([not schedule.decide(LINK, k).drop for k in range(400)])
    expected = [min(k + 1, math.floor((burst + rate * k * DT) / size)) for k in range(400)]
    assert list(passed) == expected
    assert passed[4] == 5 and passed[-1] == 103     # the burst, then one in four


def test_a_shaper_never_sends_faster_than_its_rate_and_drops_past_its_queue() -> None:
    """Delay mode: what arrives by any time t is at most burst + rate x t; each delay is what
    is owed over the rate; a message that would wait longer than max_delay_ms is dropped."""
    size, rate, burst = 100, 2000.0, 300.0          # offered 4000 B/s: twice the rate
    schedule = _schedule(size, bytes_per_s=rate, burst_bytes=burst, mode="delay",
                         max_delay_ms=200.0)
    arrivals, dropped = [], 0
    for k in range(200):
        d = schedule.decide(LINK, k)
        if d.drop:
            dropped += 1
            continue
        assert d.delay_s * 1000 <= 200.0
        assert d.delay_steps == math.ceil(d.delay_s / DT - 1e-12)
        arrivals.append(k * DT + d.delay_s)
    arrivals.sort()
    for n, t in enumerate(arrivals, 1):
        assert n * size <= burst + rate * t + 1e-6
    assert dropped > 0                         # the queue filled up: twice the rate offered
    # in the long run it delivers the rate: about half the messages
    assert abs(len(arrivals) / 200 - rate * DT / size) < 0.05


def test_below_its_rate_a_shaper_passes_everything_on_time() -> None:
    schedule = _schedule(100, bytes_per_s=8000.0, burst_bytes=100.0, mode="delay")
    assert all(schedule.decide(LINK, k).delay_s == 0.0 and not schedule.decide(LINK, k).drop
               for k in range(300))


@pytest.mark.parametrize("mode", ["drop", "delay"])
def test_the_decisions_do_not_depend_on_the_order_they_are_asked_in(mode: str) -> None:
    """The receiver may ask for a late step first (a lockstep tracker looks back, a realtime
    one decides as messages come): the schedule decides the link's earlier steps first."""
    params = dict(bytes_per_s=1500.0, burst_bytes=400.0, mode=mode, max_delay_ms=150.0)
    in_order = _schedule(120, start=0.5, **params)
    expected = [in_order.decide(LINK, k) for k in range(300)]
    shuffled = _schedule(120, start=0.5, **params)
    steps = list(range(300))
    random.Random(7).shuffle(steps)
    got = {k: shuffled.decide(LINK, k) for k in steps}
    assert [got[k] for k in range(300)] == expected
    assert all(d.drop is False and d.delay_s == 0 for d in expected[:20])   # before its window


def test_the_size_it_sees_is_the_encoded_message() -> None:
    """The size the schedule tells the fault is that of a real encoded message of the link's
    kind (with tag and checksum) at the run's last step; an early one is a few bytes smaller
    (its step and sequence number encode shorter: at most 2 + 4 bytes)."""
    from protocol.wire.messages import Command, State, encode
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    where = "fleet/x/robot/r1/state"
    last = s.steps * s.controller.exact_max_rounds
    late = State("r1", last, 1.5, s.steps, 1, (0.1, 0.2), (0.3, 0.4), 0.5)
    early = State("r1", 17, 1.5, 10, 1, (0.1, 0.2), (0.3, 0.4), 0.5)
    assert message_size(s, LINK) == len(encode(late, bytes(32), where))
    assert 0 < message_size(s, LINK) - len(encode(early, bytes(32), where)) <= 6
    links = [0.5] * len(s.neighbours("r1"))
    command = Command("r1", last, 1.5, s.steps, 1, 0.1, 0.2, (0.3, 0.4), 0.5, 0.6, (0.7, 0.8),
                      links, links)
    assert message_size(s, Link("cmd", "r1", "world")) == len(encode(command, bytes(32), where))


def test_bad_parameters_name_the_fault() -> None:
    with pytest.raises(ScenarioError, match=r"faults\[0\].*mode must be one of drop, delay"):
        load_scenario(CONFIGS / "paper-3-line.yaml",
                      ["faults=[{model: bandwidth, mode: queue}]"])
    with pytest.raises(ScenarioError, match=r"faults\[0\].*bytes_per_s must be > 0"):
        load_scenario(CONFIGS / "paper-3-line.yaml",
                      ["faults=[{model: bandwidth, bytes_per_s: 0}]"])
    with pytest.raises(ValueError, match="needs the messages' sizes"):
        FaultSchedule.from_scenario(Plan(DT, 0, (FaultSpec("bandwidth"),)))


CAPPED = ["duration=8",
          "faults=[{model: bandwidth, bytes_per_s: 4000, burst_bytes: 800, kinds: [state]}, "
          "{model: bandwidth, bytes_per_s: 6000, burst_bytes: 600, mode: delay, "
          "max_delay_ms: 100, kinds: [cmd], start: 2, stop: 6}]"]


def test_a_lockstep_fleet_under_a_bandwidth_cap_equals_the_in_process_engine(tmp_path) -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", CAPPED)
    result = run_fleet(s, tmp_path / "run", show_progress=False)
    reference = simulate(s).arrays()
    with np.load(tmp_path / "run" / "trajectory.npz") as fleet:
        for key, expected in reference.items():
            if key != "robots":
                np.testing.assert_allclose(fleet[key], expected, rtol=0, atol=1e-9,
                                           err_msg=key)
    faults = {name: p["faults_on_received"] for name, p in result.stats["processes"].items()}
    assert sum(f.get("dropped", 0) for f in faults.values()) > 0      # the cap bit
    # the shaper too: the world applied an older command while the fresh one was held
    assert faults["world"]["commands_not_fresh"] > 0
    unfaulted = simulate(load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=8"]))
    assert np.abs(reference["pose"] - unfaulted.pose).max() > 1e-6


def test_a_realtime_fleet_under_a_bandwidth_cap_counts_what_it_dropped(tmp_path) -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", CAPPED[:1] + [
        "faults=[{model: bandwidth, bytes_per_s: 3000, burst_bytes: 400, kinds: [state]}]"])
    result = run_fleet(s, tmp_path / "run", realtime=True, show_progress=False)
    dropped = sum(p["faults_on_received"].get("dropped", 0)
                  for name, p in result.stats["processes"].items() if name != "world")
    # 156-byte states a step (6240 B/s) into 3000 B/s: about half of them are dropped
    sent = len(s.edges) * 2 * s.steps
    assert 0.3 * sent < dropped < 0.7 * sent, (dropped, sent)
