"""Fault models: determinism and statistics against their closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

import faults
from faults.base import Delivery, Link, make, uniform
from faults.corruption import apply_flips
from faults.receiver import SequenceTracker
from protocol.wire.messages import Rejected, State, decode, encode

LINK = Link("state", "r1", "r2")
KEY = bytes(range(32))
WHERE = "fleet/test-run/robot/r2/state"
"""The key expression these messages are made for and taken on (the tag covers it)."""
N = 20000


def _binomial_99(p: float, n: int) -> tuple[float, float]:
    half = 2.576 * math.sqrt(p * (1 - p) / n)
    return p - half, p + half


def test_registry_and_parameter_errors() -> None:
    assert set(faults.REGISTRY) == {"noop", "latency", "loss", "bursty_loss", "duplication",
                                    "reordering", "partition", "stale_velocity", "corruption",
                                    "sensor", "bandwidth"}
    with pytest.raises(ValueError, match="unknown fault 'lag'"):
        make("lag")
    with pytest.raises(ValueError, match="unknown parameter 'latency'"):
        make("latency", latency=5)
    with pytest.raises(ValueError, match="probability must be in"):
        make("loss", probability=1.5)
    assert make("noop").decide(LINK, 1, 1) == Delivery()


def test_decisions_are_pure_and_seeded() -> None:
    a = make("loss", probability=0.3, seed=7)
    b = make("loss", probability=0.3, seed=7)
    c = make("loss", probability=0.3, seed=8)
    da = [a.decide(LINK, s, s).drop for s in range(500)]
    assert da == [b.decide(LINK, s, s).drop for s in range(500)]
    assert da == [a.decide(LINK, s, s).drop for s in range(500)]      # asking twice
    assert da != [c.decide(LINK, s, s).drop for s in range(500)]
    other = Link("state", "r2", "r1")
    assert da != [a.decide(other, s, s).drop for s in range(500)]
    u = [uniform(1, LINK, s, "x") for s in range(N)]
    assert 0.0 <= min(u) and max(u) < 1.0 and abs(np.mean(u) - 0.5) < 0.01


@pytest.mark.parametrize("p", [0.01, 0.2, 0.6])
def test_bernoulli_loss_inside_the_99_percent_interval(p: float) -> None:
    fault = make("loss", probability=p, seed=3)
    lost = sum(fault.decide(LINK, s, s).drop for s in range(N)) / N
    low, high = _binomial_99(p, N)
    assert low <= lost <= high


@pytest.mark.parametrize("p, r", [(0.05, 0.5), (0.02, 0.1), (0.1, 0.25)])
def test_gilbert_elliott_bursts(p: float, r: float) -> None:
    fault = make("bursty_loss", p=p, r=r, seed=11)
    lost = np.array([fault.decide(LINK, s, s).drop for s in range(N)])
    # runs of losses in the bad state last 1/r messages on average
    edges = np.diff(np.concatenate([[0], lost.astype(int), [0]]))
    bursts = np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]
    assert bursts.mean() == pytest.approx(1 / r, rel=0.12)
    assert lost.mean() == pytest.approx(p / (p + r), rel=0.15)
    # the decision for a message does not depend on the order in which it is asked
    fresh = make("bursty_loss", p=p, r=r, seed=11)
    assert [fresh.decide(LINK, s, s).drop for s in (5000, 17, 9000)] == list(lost[[5000, 17, 9000]])


def test_latency_within_its_tolerance() -> None:
    fault = make("latency", latency_ms=80.0, jitter_ms=20.0, dt_s=0.025, seed=2)
    delays = np.array([fault.decide(LINK, s, s).delay_s for s in range(N)]) * 1000
    assert delays.min() >= 60.0 - 1e-9 and delays.max() <= 100.0 + 1e-9
    assert delays.mean() == pytest.approx(80.0, abs=0.5)
    assert delays.std() == pytest.approx(20.0 / math.sqrt(3), rel=0.03)   # uniform jitter
    steps = {fault.decide(LINK, s, s).delay_steps for s in range(200)}
    assert steps <= {2, 3, 4}                                           # 60-100 ms of 25 ms
    assert make("latency", latency_ms=200.0, dt_s=0.025).decide(LINK, 1, 1).delay_steps == 8


def test_duplicates_are_applied_exactly_once() -> None:
    fault = make("duplication", probability=0.3, seed=5)
    tracker = SequenceTracker()
    applied = 0
    copies = 0
    for s in range(N):
        for _ in range(fault.decide(LINK, s, s).copies):
            copies += 1
            applied += tracker.accept("r1", s)
    assert applied == N
    assert tracker.duplicates == copies - N
    low, high = _binomial_99(0.3, N)
    assert low <= tracker.duplicates / N <= high


def test_reordering_is_detected_by_sequence_numbers() -> None:
    fault = make("reordering", probability=0.1, hold_steps=3, seed=9)
    arrivals = sorted(((s + fault.decide(LINK, s, s).delay_steps, s) for s in range(N)))
    tracker = SequenceTracker()
    for _, s in arrivals:
        assert tracker.accept("r1", s)
    held = sum(fault.decide(LINK, s, s).delay_steps > 0 for s in range(N))
    # a held message is overtaken by the next ones unless they were held too
    assert 0.75 * held <= tracker.reordered <= held
    assert tracker.duplicates == 0


def test_partition_cuts_both_directions_between_groups() -> None:
    fault = make("partition", groups=[["r1", "r2"], ["r3", "world"]])
    drop = lambda a, b: fault.decide(Link("state", a, b), 1, 1).drop  # noqa: E731
    assert drop("r1", "r3") and drop("r3", "r1") and drop("r2", "world")
    assert not drop("r1", "r2") and not drop("r3", "world") and not drop("r4", "r1")
    with pytest.raises(ValueError, match="is in partition groups 0 and 1"):
        make("partition", groups=[["r1"], ["r1"]])


def test_stale_velocity_only_on_state_links() -> None:
    fault = make("stale_velocity", steps=8)
    assert fault.decide(LINK, 1, 1).velocity_age_steps == 8
    assert fault.decide(Link("sense", "world", "r1"), 1, 1) == Delivery()


def test_corrupted_payloads_are_rejected_never_raised() -> None:
    fault = make("corruption", probability=1.0, bits=3, seed=4)
    rejected = 0
    for s in range(2000):
        msg = State("r1", s, 1.0, s, 1, (0.5, -0.25), (0.1, 0.2), 0.0)
        raw = encode(msg, KEY, WHERE)
        flips = fault.decide(LINK, s, s).flip_bits
        out = decode(apply_flips(raw, flips), State, "r1", KEY, WHERE)
        assert isinstance(out, Rejected) and out.reason == "checksum"
        rejected += 1
    assert rejected == 2000
    assert apply_flips(b"\x00\x00", (3, 3 + 16)) == b"\x08\x00"    # coinciding: flipped once
    assert apply_flips(b"\x00", (3,)) == b"\x08" and apply_flips(b"", (1,)) == b""


def test_sensor_noise_and_dropout_statistics() -> None:
    fault = make("sensor", noise_std_m=0.05, dropout_probability=0.1, seed=6)
    sense = Link("sense", "world", "r1")
    decisions = [fault.decide(sense, s, s) for s in range(N)]
    noise = np.array([d.sensor_noise for d in decisions])
    assert noise.mean(axis=0) == pytest.approx([0.0, 0.0], abs=0.002)
    assert noise.std(axis=0) == pytest.approx([0.05, 0.05], rel=0.03)
    low, high = _binomial_99(0.1, N)
    assert low <= np.mean([d.sensor_dropout for d in decisions]) <= high
    assert fault.decide(LINK, 1, 1) == Delivery()


def test_combined_faults_add_up() -> None:
    d = Delivery(delay_s=0.01, delay_steps=1, flip_bits=(3,)).combine(
        Delivery(drop=True, delay_s=0.02, copies=2, flip_bits=(5,), velocity_age_steps=4))
    assert d.drop and d.delay_s == pytest.approx(0.03) and d.delay_steps == 1
    assert d.copies == 2 and d.flip_bits == (3, 5) and d.velocity_age_steps == 4


def _stage(faults_yaml: str):
    from pathlib import Path

    from faults.schedule import FaultSchedule
    from faults.receiving_stage import ReceivingStage
    from protocol.scenario.loading import load_scenario
    s = load_scenario(Path(__file__).parents[1] / "configs" / "paper-3-line.yaml",
                      [f"faults={faults_yaml}"])
    return ReceivingStage(FaultSchedule.from_scenario(s), realtime=False)


def test_the_receiving_stage_corrupts_then_lets_the_decoder_judge_and_counts() -> None:
    from collections import Counter, defaultdict
    from types import SimpleNamespace
    stage = _stage("[{model: corruption, probability: 0.5, bits: 2}]")
    from protocol.session.transport import Transport
    from protocol.wire.messages import RunCodec
    transport = SimpleNamespace(rejected=defaultdict(Counter), codec=RunCodec(KEY))
    transport.reject = lambda key, reason: Transport.reject(transport, key, reason)
    transport.verdict = lambda raw, expected, sender, where: Transport.verdict(
        transport, raw, expected, sender, where)
    lost = 0
    for step in range(400):
        msg = State("r1", step, 1.0, step, 1, (0.5, -0.25), (0.1, 0.2), 0.0)
        sample = SimpleNamespace(key=WHERE, payload=encode(msg, KEY, WHERE))
        reason = stage.corruption(LINK, step, sample.payload,
                                 lambda raw: transport.verdict(raw, State, "r1", sample.key))
        if reason is not None:               # the stage's verdict, counted by the transport
            transport.reject(sample.key, reason)
            lost += 1
            assert stage.held(LINK, step) != step           # lost like a drop
        else:
            assert stage.held(LINK, step) == step
    assert 150 < lost < 250
    assert transport.rejected[WHERE] == {"checksum": lost} and stage.counts["corrupted"] == lost


def test_the_receiving_stage_skips_steps_a_lost_sender_never_sent() -> None:
    stage = _stage("[{model: latency, latency_ms: 50}]")          # 2 steps of 25 ms
    assert stage.held(LINK, 5) == 3
    for step in range(6, 12):                                   # the sender is away
        stage.mark_unsent(LINK, step)
        stage.held(LINK, step)
    assert stage.held(LINK, 12) == 5 and stage.held(LINK, 14) == 12
    stage.restart()                                              # a new session
    assert stage.held(LINK, 14, floor=14) is None


def test_the_receive_stage_returns_a_verdict_and_leaves_the_counting_to_the_process() -> None:
    from pathlib import Path

    from faults.schedule import FaultSchedule
    from faults.receiving_stage import ARRIVED, ReceivingStage
    from protocol.scenario.loading import load_scenario

    def make_stage(faults_yaml: str, realtime: bool) -> ReceivingStage:
        s = load_scenario(Path(__file__).parents[1] / "configs" / "paper-3-line.yaml",
                          [f"faults={faults_yaml}"])
        return ReceivingStage(FaultSchedule.from_scenario(s), realtime)

    def judge(raw: bytes) -> str | None:
        out = decode(raw, State, "r1", KEY, WHERE)
        return out.reason if isinstance(out, Rejected) else None

    msgs = [State("r1", step + 1, 1.0, step, 1, (0.5, -0.25), (0.1, 0.2), 0.0)
            for step in range(200)]
    assert make_stage("[]", True).receive(msgs[0], encode(msgs[0], KEY, WHERE), LINK, judge) is ARRIVED
    corrupting = "[{model: corruption, probability: 0.5, bits: 2}]"
    for realtime in (False, True):
        stage = make_stage(corrupting, realtime)
        verdicts = [stage.receive(m, encode(m, KEY, WHERE), LINK, judge) for m in msgs]
        lost = [v for v in verdicts if v.content_lost]
        assert 60 < len(lost) < 140 and {v.rejected for v in lost} == {"checksum"}
        assert all(v.arrived != realtime for v in lost)     # lockstep: it still arrived
        kept = [v for v in verdicts if not v.content_lost]
        assert all(v.rejected is None and v.arrived != realtime for v in kept)
        assert stage.counts["corrupted"] == len(lost)
        if realtime:                                        # held by the delay line until due
            assert len(stage.due()) == len(kept)
