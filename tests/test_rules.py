"""The rules every engine shares (`protocol/rules/`): each asserted on its own, without processes."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from faults.base import Link
from faults.schedule import DeliveryTracker, FaultSchedule, VelocityHistory
from protocol.wire.messages import Sense, State
from protocol.scenario.loading import load_scenario
from protocol.rules.control_point import control_point, control_points
from protocol.rules.inputs import LockstepInputs, RealtimeInputs, held_state
from protocol.rules.membership import (STOP, LossPolicy, Membership, events_by_step, is_leaving,
                                       keeps_memory)
from protocol.rules.steps import step_of
from protocol.rules.trajectory import ROW_KEYS, TRAJECTORY_KEYS, trajectory_arrays

CONFIGS = Path(__file__).parents[1] / "configs"
NEIGHBOURS = [("r1", 1.0), ("r3", 0.5)]


def scenario(*overrides: str):
    return load_scenario(CONFIGS / "paper-4-agents.yaml", list(overrides))


def state(sender: str, step: int, round_: int = 1, velocity: float = 0.0) -> State:
    return State(sender, step + 1, 0.0, step, round_, (float(step), 0.0), (velocity, 0.0), 0.0)


class Counter:
    def __init__(self) -> None:
        self.counts: dict[str, int] = {}

    def count(self, what: str, n: int = 1) -> None:
        self.counts[what] = self.counts.get(what, 0) + int(n)


def lockstep_inputs(schedule: FaultSchedule) -> tuple[LockstepInputs, DeliveryTracker, Counter]:
    tracker, counter = DeliveryTracker(schedule), Counter()
    initial = Sense("world", 0, 0.0, -1, 0.0, (1.0, 2.0, 0.0), (0.0, 0.0), False, 0.0, False, [])
    return LockstepInputs("r2", NEIGHBOURS, schedule, lambda: tracker, counter, initial), \
        tracker, counter


# --- control point, steps, trajectory schema -------------------------------------------------

def test_the_control_point_is_d_ahead_along_the_heading() -> None:
    ax, ay, c, s = control_point(1.0, 2.0, math.pi / 2, 0.5)
    assert (c, s) == (math.cos(math.pi / 2), 1.0)
    assert ax == pytest.approx(1.0) and ay == 2.5
    pose = np.random.default_rng(3).normal(size=(5, 4, 3))
    scalar = np.array([[control_point(*p, 0.1)[:2] for p in row] for row in pose])
    np.testing.assert_allclose(control_points(pose, 0.1), scalar, rtol=0, atol=1e-15)


def test_an_event_lands_on_the_nearest_step() -> None:
    assert step_of(1.0, 0.025) == 40
    assert step_of(1.012, 0.025) == 40 and step_of(1.013, 0.025) == 41
    assert step_of(0.0, 0.1) == 0
    assert isinstance(step_of(0.3, 0.1), int)


def test_the_trajectory_schema_is_one_order_and_complete() -> None:
    rows = {key: np.zeros(2) for key in ROW_KEYS}
    arrays = trajectory_arrays(np.arange(2.0), ("r1",), rows)
    assert tuple(arrays) == TRAJECTORY_KEYS and arrays["robots"].tolist() == ["r1"]
    with pytest.raises(ValueError, match="missing \\['live'\\]"):
        trajectory_arrays(np.arange(2.0), ("r1",), {k: v for k, v in rows.items() if k != "live"})
    with pytest.raises(ValueError, match="unexpected \\['extra'\\]"):
        trajectory_arrays(np.arange(2.0), ("r1",), {**rows, "extra": np.zeros(2)})


def test_a_robot_process_loads_neither_numpy_nor_numba_through_the_rules() -> None:
    code = "import agent.process, sys; print(sorted({'numpy', 'numba'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], cwd=CONFIGS.parent, capture_output=True,
                         text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"


# --- membership and the loss policy ----------------------------------------------------------

def test_hold_keeps_the_last_command_for_hold_s_then_stops() -> None:
    policy = LossPolicy("hold", hold_s=0.1, dt=0.025)        # 4 steps: since .. since + 3
    members = Membership(policy)
    members.lose(1, 10, (0.3, -0.2))
    assert [members.lost_command(1, k) for k in range(10, 16)] == \
        [(0.3, -0.2)] * 4 + [STOP] * 2
    assert members.is_lost(1) and not members.is_lost(0)
    members.rejoin(1)
    assert not members.is_lost(1)


def test_a_robot_lost_at_step_0_or_under_stop_gets_no_command() -> None:
    assert not LossPolicy("hold", 1.0, 0.025).holds(since=0, k=0)
    assert LossPolicy("hold", 1.0, 0.025).holds(since=1, k=1)
    stop = Membership(LossPolicy("stop", 1.0, 0.025))
    stop.lose(0, 5, (1.0, 1.0))
    assert stop.lost_command(0, 5) == STOP


def test_events_by_step_in_the_scenarios_order_and_what_each_means() -> None:
    s = scenario("on_robot_loss={action: continue, command: hold, hold_s: 0.5}",
                 "process_events=[{action: freeze, robot: r2, at: 1.0}, "
                 "{action: kill, robot: r3, at: 1.01}, {action: thaw, robot: r2, at: 2.0}]")
    at = events_by_step(s)
    k1, k2 = step_of(1.0, s.dt), step_of(2.0, s.dt)
    assert at[k1] == [(1, "freeze"), (2, "kill")] and at[k2] == [(1, "thaw")]
    assert is_leaving("kill") and is_leaving("freeze") and not is_leaving("restart")
    assert keeps_memory("thaw") and not keeps_memory("restart")


# --- inputs: lockstep ------------------------------------------------------------------------

def test_lockstep_without_faults_waits_for_every_counted_neighbour() -> None:
    inputs, _, _ = lockstep_inputs(FaultSchedule.from_scenario(scenario()))
    assert inputs.offer(state("r1", 3), (3, 1)) is None
    assert inputs.ready(3, 1, lambda nid: True) is None          # r3 not in yet
    ready = inputs.ready(3, 1, lambda nid: nid != "r3")          # r3 left out: go on
    assert ready is not None and [st.sender for st in ready.states] == ["r1"]
    assert ready.weights == [1.0]
    assert inputs.offer(state("r3", 2), (3, 1)) == "stale"


def test_lockstep_uses_the_round_it_is_at() -> None:
    inputs, _, _ = lockstep_inputs(FaultSchedule.from_scenario(scenario()))
    for nid, _ in NEIGHBOURS:
        inputs.offer(state(nid, 4, 2, velocity=2.0), (4, 1))
    assert inputs.ready(4, 1, lambda nid: True) is None
    ready = inputs.ready(4, 2, lambda nid: True)
    assert ready is not None and ready.velocities == [(2.0, 0.0), (2.0, 0.0)]


def test_under_latency_a_robot_holds_the_newest_delivered_and_waits_for_it_to_arrive() -> None:
    schedule = FaultSchedule.from_scenario(scenario("faults=[{model: latency, latency_ms: 50}]"))
    inputs, tracker, counter = lockstep_inputs(schedule)
    delay = schedule.decide(inputs.links["r1"], 0).delay_steps
    assert delay >= 1
    for k in range(delay):                     # nothing delivered yet: everyone left out
        ready = inputs.ready(k, 1, lambda nid: True)
        assert ready is not None and ready.states == []
    k = delay
    assert inputs.ready(k, 1, lambda nid: True) is None         # held step 0, not here yet
    for nid, _ in NEIGHBOURS:
        inputs.offer(state(nid, 0), (k, 1))
    ready = inputs.ready(k, 1, lambda nid: True)
    assert ready is not None and [st.step for st in ready.states] == [0, 0]
    assert counter.counts["delayed"] == 2


def test_held_state_leaves_out_an_uncounted_sender_but_still_tracks_it() -> None:
    schedule = FaultSchedule.from_scenario(scenario("faults=[{model: stale_velocity, steps: 2}]"))
    tracker, velocities = DeliveryTracker(schedule), VelocityHistory()
    link = Link("state", "r1", "r2")
    assert held_state(tracker, schedule, velocities, link, 5, 0, sender_counted=False) is None
    assert tracker.last[link] == 5
    held = [held_state(tracker, schedule, velocities, link, k, 0, True) for k in range(6, 10)]
    assert [h.step for h in held] == [6, 7, 8, 9]
    assert [h.velocity_step for h in held] == [6, 6, 6, 7]    # two steps older, once used


def test_a_lost_senders_steps_are_never_held() -> None:
    schedule = FaultSchedule.from_scenario(scenario("faults=[{model: latency, latency_ms: 50}]"))
    inputs, tracker, _ = lockstep_inputs(schedule)
    link = inputs.links["r1"]
    delay = schedule.decide(link, 0).delay_steps
    for k in range(10, 14):                     # r1 away: it sent nothing of these steps
        inputs.absent_senders(["r1"], k)
    held = [tracker.newest(link, k) for k in range(10, 14 + delay)]
    assert max(held) == 9                       # what it sent before it left still arrives
    assert tracker.newest(link, 14 + delay) == 14


def test_the_sensing_measured_is_the_newest_delivered_else_the_start_pose() -> None:
    schedule = FaultSchedule.from_scenario(scenario(
        "faults=[{model: latency, latency_ms: 50, kinds: [sense]}]"))
    inputs, _, counter = lockstep_inputs(schedule)

    def sense(k: int) -> Sense:
        return Sense("world", k, 0.0, k, 0.0, (float(k), 0.0, 0.0), (0.0, 0.0), False, 0.0,
                     False, [])
    delay = schedule.decide(inputs.sense_link, 0).delay_steps
    measured = [inputs.measurement(sense(k), False, lambda link, msg: msg).pose[0]
                for k in range(6)]
    # the start pose's x (1.0) until the first sensing is delivered, then k - delay
    assert delay == 2 and measured == [1.0, 1.0, 0.0, 1.0, 2.0, 3.0]
    lost = inputs.measurement(sense(6), True, lambda link, msg: msg)      # content lost:
    assert lost.pose[0] == 4.0                                            # step 4 still held
    assert counter.counts["sense_stale"] >= 2


# --- inputs: realtime ------------------------------------------------------------------------

def test_realtime_is_ready_when_every_neighbour_sent_this_period() -> None:
    inputs = RealtimeInputs("r2", NEIGHBOURS, FaultSchedule.from_scenario(scenario()))
    inputs.offer(state("r1", 7), (7, 1))
    inputs.offer(state("r3", 6), (7, 1))
    assert inputs.ready(7, ["r1", "r3"]) is None
    fallback = inputs.fallback(["r1", "r3"])                   # latest value wins
    assert fallback is not None and [st.step for st in fallback.states] == [7, 6]
    inputs.offer(state("r3", 5), (7, 1))                       # older: does not replace
    inputs.offer(state("r3", 7), (7, 1))
    ready = inputs.ready(7, ["r1", "r3"])
    assert ready is not None and ready.weights == [1.0, 0.5]
    assert inputs.fallback(["r1", "r4"]) is None               # one has sent nothing


def test_realtime_stale_velocity_swaps_in_an_older_states_velocity() -> None:
    schedule = FaultSchedule.from_scenario(scenario("faults=[{model: stale_velocity, steps: 2}]"))
    inputs = RealtimeInputs("r2", NEIGHBOURS, schedule)
    link = Link("state", "r1", "r2")
    for k in range(4):
        inputs.offer(state("r1", k, velocity=float(k)), (k, 1), link)
    assert inputs.latest["r1"].step == 3 and inputs.latest["r1"].alpha_dot == (1.0, 0.0)


def test_realtime_measurement_goes_through_the_sensor_fault_only_under_faults() -> None:
    msg = SimpleNamespace(step=1)
    marked = SimpleNamespace(step=1, faulty=True)
    plain = RealtimeInputs("r2", NEIGHBOURS, FaultSchedule.from_scenario(scenario()))
    assert plain.measurement(msg, False, lambda link, m: marked) is msg     # type: ignore[arg-type]
    faulty = RealtimeInputs("r2", NEIGHBOURS, FaultSchedule.from_scenario(
        scenario("faults=[{model: sensor, noise_std_m: 0.01}]")))
    assert faulty.measurement(msg, False, lambda link, m: marked) is marked  # type: ignore[arg-type]


def test_a_lost_robot_sent_nothing_on_any_of_its_links() -> None:
    from faults.base import Link
    from protocol.rules.membership import unsent_links
    nbrs = {"r1": ["r2", "r3"], "r2": ["r1"]}.get
    every = unsent_links(["r1"], nbrs)
    assert every == [Link("state", "r1", "r2"), Link("state", "r1", "r3"),
                     Link("cmd", "r1", "world")]
    assert unsent_links(["r1"], nbrs, "world") == [Link("cmd", "r1", "world")]
    assert unsent_links(["r1", "r2"], nbrs, "r3") == [Link("state", "r1", "r3")]
