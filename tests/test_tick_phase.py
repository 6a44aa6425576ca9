"""The realtime world's ticks locked to the odometry's phase (`world.tick_phase`), against a
stream of arrivals whose phase is known in closed form."""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import pytest

from world.clock import RealtimeWorldClock
from world.tick_phase import EARLIEST_FRACTION, LATEST_FRACTION, MARGIN_S, TickPhase, phase_error

DT = 0.025


def test_the_phase_error_is_the_lag_less_the_margin_modulo_the_period():
    assert phase_error(MARGIN_S, MARGIN_S, DT) == 0.0
    assert phase_error(MARGIN_S + 0.005, MARGIN_S, DT) == pytest.approx(0.005)
    # the odometry came 1 ms after the tick: the newest one used is almost a period old, and
    # the tick was 1 ms + margin too early
    assert phase_error(DT - 0.001, MARGIN_S, DT) == pytest.approx(-0.001 - MARGIN_S)
    assert phase_error(3 * DT + MARGIN_S + 0.004, MARGIN_S, DT) == pytest.approx(0.004)


def lags(phase: TickPhase, odometry_phase: float, ticks: int,
         delayed: Callable[[int], float] = lambda j: 0.0) -> list[float]:
    """Ticks at t0 + k DT (t0 moved by `phase`) over odometry sent at odometry_phase + j DT
    and arriving `delayed(j)` later. Per tick, how long after the newest odometry that has
    arrived the tick came."""
    t0 = 0.0
    out = []
    for k in range(ticks):
        tick = t0 + k * DT
        j = math.floor((tick - odometry_phase) / DT)
        arrival = odometry_phase + j * DT + delayed(j)
        if arrival > tick:              # not in yet at the tick: the one before is used
            arrival = odometry_phase + (j - 1) * DT + delayed(j - 1)
        lag = tick - arrival
        out.append(lag)
        t0 -= phase.observe(lag)
    return out


def expected_lag(odometry_phase: float) -> float:
    """Closed form: ticks at k DT wait (-phase) mod DT after the newest odometry; the lock
    moves them by the shift within [-LATEST, +EARLIEST] DT that leaves the wait nearest above
    the margin: to the margin if that is within reach, else as early as allowed."""
    start = (-odometry_phase) % DT
    for shift in sorted((start - MARGIN_S + m * DT for m in (-1, 0, 1)), reverse=True):
        if -LATEST_FRACTION * DT - 1e-12 <= shift <= EARLIEST_FRACTION * DT + 1e-12:
            return MARGIN_S
    return (start - EARLIEST_FRACTION * DT) % DT


@pytest.mark.parametrize("odometry_phase", [i * DT / 16 for i in range(16)])
def test_from_any_phase_the_ticks_come_as_soon_after_the_odometry_as_the_bounds_allow(
        odometry_phase):
    phase = TickPhase(DT)
    seen = lags(phase, odometry_phase, 60)
    want = expected_lag(odometry_phase)
    assert all(abs(lag - want) < 1e-6 for lag in seen[-20:]), (want, seen)
    assert -LATEST_FRACTION * DT - 1e-12 <= phase.shifted_s <= EARLIEST_FRACTION * DT + 1e-12


def test_the_bounds_leave_the_robots_their_deadlines():
    """The robots answer by start + (k + 3/4) dt on their own clocks: a sensing more than a
    quarter period early would fall in the previous period, one late by s leaves 3/4 - s."""
    assert EARLIEST_FRACTION < 0.25 and LATEST_FRACTION <= 0.1
    reached = set()
    for i in range(64):
        phase = TickPhase(DT)
        lags(phase, i * DT / 64, 60)
        reached.add(round(phase.shifted_s / DT, 6))
    assert max(reached) == pytest.approx(EARLIEST_FRACTION)
    assert min(reached) == pytest.approx(-LATEST_FRACTION, abs=1 / 64)


def test_a_few_slow_deliveries_do_not_move_the_ticks():
    """Every 7th odometry comes 1.9 ms late (still before the tick): the median of the last
    ticks is what is followed, so the others keep coming exactly the margin before their
    tick."""
    phase = TickPhase(DT)
    seen = lags(phase, 0.021, 400, delayed=lambda j: 0.0019 if j % 7 == 0 else 0.0)
    on_time = [lag for k, lag in enumerate(seen) if k > 100 and abs(lag - MARGIN_S) > 1e-6
               and abs(lag - (MARGIN_S - 0.0019)) > 1e-6]
    assert on_time == []
    moved = phase.shifted_s
    assert all(phase.observe(None) == 0.0 for _ in range(5)) and phase.shifted_s == moved


@pytest.mark.parametrize("odometry_hz", [30.0, 40.4, 39.6])
def test_odometry_at_another_rate_cannot_speed_up_or_slow_down_the_run(odometry_hz):
    """Odometry at 30 Hz beside 40 Hz ticks (phases that beat), or at 1 % more or less than
    40 Hz (a phase that walks away at 10 ms a second): the ticks never leave their bounds
    around start + k dt, so the run keeps its rate."""
    phase = TickPhase(DT)
    shifts = []
    rng = random.Random(3)
    t0 = 0.0
    for k in range(20_000):
        tick = t0 + k * DT
        arrival = math.floor(tick * odometry_hz) / odometry_hz - rng.uniform(0.0, 0.001)
        t0 -= phase.observe(tick - arrival)
        shifts.append(phase.shifted_s)
    assert -LATEST_FRACTION * DT - 1e-12 <= min(shifts)
    assert max(shifts) <= EARLIEST_FRACTION * DT + 1e-12
    if odometry_hz != 30.0:       # a walking phase is followed as far as the bounds allow
        assert max(shifts) > EARLIEST_FRACTION * DT - 1e-6


def test_no_odometry_moves_nothing():
    phase = TickPhase(DT)
    assert all(phase.observe(None) == 0.0 for _ in range(50))
    assert phase.observe(math.nan) == 0.0
    assert phase.shifted_s == 0.0


def test_the_realtime_clock_moves_its_ticks_by_what_the_phase_says():
    clock = RealtimeWorldClock(DT, 3, answer_early=True, phase=TickPhase(DT, window=1, gain=1.0))
    clock.t0 = 100.0
    clock.follow(4, newest_at=100.0 + 4 * DT - MARGIN_S - 0.001)   # 1 ms too late
    assert clock.t0 == pytest.approx(100.0 - 0.001)
    clock.follow(5, None)
    assert clock.t0 == pytest.approx(100.0 - 0.001)
    assert clock.stats()["ticks_moved_earlier_ms"] == pytest.approx(1.0)
    plain = RealtimeWorldClock(DT, 3, answer_early=True)
    plain.t0 = 100.0
    plain.follow(4, 99.0)
    assert plain.t0 == 100.0 and "ticks_moved_earlier_ms" not in plain.stats()
