"""A robot's turns that no message brings.

- Lockstep, the start: a robot's sensing of step 0 and its neighbours' states come from other
  senders than its start order, in any order; whichever comes last, it computes step 0.
- Realtime, the deadline: the robot's own thread takes the turn at three quarters of a period
  when a sensing still waits for its states there (and only then).

A robot process is driven here in-process over loopback Zenoh: the test plays the world, the
orchestrator and the robot's neighbours, with the run's key."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from types import SimpleNamespace

from conftest import CONFIGS, wait_for
from agent.clock import LockstepRobotClock, RealtimeRobotClock
from agent.process import Agent, Stop, loop, wait_until_started
from faults.schedule import FaultSchedule
from faults.receiving_stage import ReceivingStage
from orchestrator.run.processes import free_ports
from protocol.scenario.loading import load_scenario
from protocol.session.transport import Transport, session_config
from protocol.wire import keys
from protocol.wire.messages import Command, Control, Sense, State, decode, encode, new_run_key

RUN = "start-race"



def _put(driver, where: str, msg, run_key: bytes) -> None:
    """Put a message as its true sender would: made for the key it goes on."""
    driver.session.put(where, encode(msg, run_key, where))

@contextmanager
def robot_sessions() -> Iterator[tuple[Transport, Transport, bytes]]:
    """The robot's session (listening on a free loopback port, callbacks in Zenoh's thread as
    in a robot process) and the test's own, which plays every other process; the run key."""
    port, = free_ports(1)
    endpoint = f"tcp/127.0.0.1:{port}"
    run_key = new_run_key()
    with Transport(session_config([endpoint], []), run_key, direct=True) as robot_side, \
            Transport(session_config([], [endpoint]), run_key) as driver:
        yield robot_side, driver, run_key


def start_robot(agent: Agent, join: bool = False) -> tuple[threading.Thread,
                                                           list[BaseException]]:
    """The robot's wait for its start (`join`: to be connected, as a restarted robot) and its
    loop, in a thread; what ended it is kept."""
    ended: list[BaseException] = []

    def run_robot() -> None:
        try:
            wait_until_started(agent, 20.0, join=join)
            loop(agent)
        except BaseException as why:    # noqa: B902 (the test reads it)
            ended.append(why)

    robot = threading.Thread(target=run_robot, name="robot")
    robot.start()
    return robot, ended



def test_a_robot_whose_start_comes_after_all_its_inputs_of_step_0_computes_step_0() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    rid = "r2"
    neighbours = [nid for nid, _ in s.neighbours(rid)]
    with robot_sessions() as (robot_side, driver, run_key):
        agent = Agent(s, rid, RUN, robot_side, LockstepRobotClock(),
                      ReceivingStage(FaultSchedule.from_scenario(s), False))
        robot, ended = start_robot(agent)
        try:
            published: dict[str, list] = {"state": [], "cmd": []}
            for tag, key, kind in (("state", keys.state(RUN, rid), State),
                                   ("cmd", keys.command(RUN, rid), Command)):
                driver.session.declare_subscriber(
                    key, lambda sample, tag=tag, kind=kind: published[tag].append(
                        decode(sample.payload.to_bytes(), kind, rid, run_key,
                               str(sample.key_expr))))
            for who in (keys.WORLD, keys.ORCHESTRATOR, *neighbours):
                driver.declare_token(keys.alive(RUN, who))
            wait_for(lambda: driver.token_alive(keys.ready(RUN, rid)), what="ready")
            now = time.time()
            pose = s.robots[s.index_of(rid)].pose
            _put(driver, keys.sense(RUN, rid), Sense(
                keys.WORLD, 1, now, 0, 0.0, pose, (0.0, 0.0), False, 0.0, False, []), run_key)
            for seq, nid in enumerate(neighbours, 1):
                _put(driver, keys.state(RUN, nid), State(
                    nid, seq, now, 0, 1, (0.5 * seq, -1.0), (0.0, 0.0), 0.0), run_key)
            # the robot has taken all of them before it hears of the start
            taken = [keys.sense(RUN, rid), *(keys.state(RUN, nid) for nid in neighbours)]
            wait_for(lambda: all(robot_side.received[k] == 1 for k in taken),
                      what="the sensing and the states taken")
            wait_for(lambda: len(published["state"]) == 1, what="its state of step 0 out")
            assert not published["cmd"] and not ended
            _put(driver, keys.control(RUN), Control(
                keys.ORCHESTRATOR, 1, time.time(), "start", -1), run_key)
            wait_for(lambda: published["cmd"], timeout=5.0, what="a command of step 0")
            (command,) = published["cmd"]
            assert isinstance(command, Command) and (command.step, command.round) == (0, 1)
            _put(driver, keys.control(RUN), Control(
                keys.ORCHESTRATOR, 2, time.time(), "stop", -1), run_key)
            robot.join(10.0)
            assert not robot.is_alive()
            assert len(ended) == 1 and isinstance(ended[0], Stop), ended
        finally:
            if robot.is_alive():            # unblock a robot that never computed
                _put(driver, keys.control(RUN), Control(
                    keys.ORCHESTRATOR, 3, time.time(), "stop", -1), run_key)
                robot.join(10.0)



def test_a_realtime_robot_takes_its_deadline_turns_itself() -> None:
    """Realtime: the turn at three quarters of a period is the robot's own (its other turns run
    where Zenoh delivers, and no message comes then). An answered period has no such turn, and
    the next sensing, finding the last deadline passed, must still wait for its own period's
    states, not compute at once with those of the one before (stale). And a period whose
    states never come is computed at its deadline with the latest ones. dt = 0.2 s leaves the
    test's messages a wide window."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["dt=0.2"])
    rid = "r2"
    neighbours = [nid for nid, _ in s.neighbours(rid)]
    with robot_sessions() as (robot_side, driver, run_key):
        agent = Agent(s, rid, RUN, robot_side, RealtimeRobotClock(s.dt),
                      ReceivingStage(FaultSchedule.from_scenario(s), True))
        robot, ended = start_robot(agent)
        try:
            commands: list[tuple[Command, float]] = []
            driver.session.declare_subscriber(
                keys.command(RUN, rid), lambda sample: commands.append(
                    (decode(sample.payload.to_bytes(), Command, rid, run_key,
                            str(sample.key_expr)), time.time())))
            for who in (keys.WORLD, keys.ORCHESTRATOR, *neighbours):
                driver.declare_token(keys.alive(RUN, who))
            wait_for(lambda: driver.token_alive(keys.ready(RUN, rid)), what="ready")
            start = time.time()
            _put(driver, keys.control(RUN), Control(
                keys.ORCHESTRATOR, 1, start, "start", -1), run_key)
            pose = s.robots[s.index_of(rid)].pose

            def period(k: int, with_states: bool) -> None:
                wait_for(lambda: time.time() >= start + k * s.dt, what=f"period {k}")
                _put(driver, keys.sense(RUN, rid), Sense(
                    keys.WORLD, k + 1, time.time(), k, k * s.dt, pose, (0.0, 0.0), False, 0.0,
                    False, []), run_key)
                for seq, nid in enumerate(neighbours if with_states else [], 1):
                    _put(driver, keys.state(RUN, nid), State(
                        nid, 10 * k + seq, time.time(), k, 1, (0.5 * seq, -1.0), (0.0, 0.0),
                        0.0), run_key)

            def steps() -> list[int]:
                return [c.step for c, _ in commands]
            period(0, with_states=True)
            wait_for(lambda: steps() == [0], timeout=5.0, what="the command of period 0")
            # the sensing of period 1 comes after period 0's deadline, its states right after
            period(1, with_states=True)
            wait_for(lambda: steps() == [0, 1], timeout=5.0, what="the command of period 1")
            assert agent.clock.stale_inputs == 0, "period 1 computed before its states came"
            # period 2: no state comes; the robot computes at its deadline, with the latest
            period(2, with_states=False)
            wait_for(lambda: steps() == [0, 1, 2], timeout=5.0, what="the command of period 2")
            assert agent.clock.stale_inputs == 1
            assert commands[2][1] >= start + 2.75 * s.dt - 0.01, "computed before its deadline"
            assert not ended
            _put(driver, keys.control(RUN), Control(
                keys.ORCHESTRATOR, 2, time.time(), "stop", -1), run_key)
            robot.join(10.0)
            assert not robot.is_alive()
            assert len(ended) == 1 and isinstance(ended[0], Stop), ended
        finally:
            if robot.is_alive():
                _put(driver, keys.control(RUN), Control(
                    keys.ORCHESTRATOR, 3, time.time(), "stop", -1), run_key)
                robot.join(10.0)


def test_a_realtime_deadline_is_waited_for_only_by_a_sensing_that_waits() -> None:
    """The realtime clock's rule on its own (a stand-in robot): with its period answered the
    loop waits for the next message, not for the deadline; a sensing that comes after the
    deadline starts the next period and waits for its states (not the fallback, not a late
    tick); a sensing that came before the deadline and still waits takes the fallback."""
    dt = 0.2
    clock = RealtimeRobotClock(dt)
    answered = {"pending": False}
    fallbacks: list[list[str]] = []
    robot = SimpleNamespace(
        pending=lambda: answered["pending"], sensed_at=0.0, step=0, nbr_ids=["r1"],
        lost=frozenset(), alive={"r1"}, next_due=lambda: None,
        inputs=SimpleNamespace(ready=lambda step, active: None,
                               fallback=lambda active: fallbacks.append(active) or "latest"))
    clock.t0 = time.monotonic() - 0.9 * dt          # period 0's deadline (0.75 dt) is past
    clock._enter(0)
    assert clock.wait_s(robot) > dt, "an answered period waits for its deadline"
    # period 1's sensing comes (0.9 dt: after period 0's deadline)
    robot.sensed_at, robot.step, answered["pending"] = time.monotonic(), 1, True
    assert clock.inputs(robot) is None and not fallbacks and clock.late_ticks == 0
    assert clock.deadline > time.monotonic(), "the new period's deadline is ahead"
    assert 0 < clock.wait_s(robot) <= dt
    # its deadline passes with the states still missing: the latest ones
    wait_for(lambda: time.monotonic() >= clock.deadline, what="period 1's deadline")
    assert clock.inputs(robot) == "latest" and fallbacks == [["r1"]]
    assert clock.stale_inputs == 1


def test_a_restarted_robot_refuses_a_sensing_sent_before_it_joined() -> None:
    """A robot joining a running fleet takes any step for its first sensing (it does not know
    the run's); a capture of its sensing from before it joined, put again on its own key by an
    outsider, is refused as stale, and the world's next sensing is taken."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    rid = "r3"
    neighbours = [nid for nid, _ in s.neighbours(rid)]
    with robot_sessions() as (robot_side, driver, run_key):
        agent = Agent(s, rid, RUN, robot_side, LockstepRobotClock(),
                      ReceivingStage(FaultSchedule.from_scenario(s), False), join=True)
        robot, ended = start_robot(agent, join=True)
        try:
            states: list = []
            driver.session.declare_subscriber(keys.state(RUN, rid), lambda sample: states.append(
                decode(sample.payload.to_bytes(), State, rid, run_key, str(sample.key_expr))))
            for who in (keys.WORLD, keys.ORCHESTRATOR, *neighbours):
                driver.declare_token(keys.alive(RUN, who))
            wait_for(lambda: driver.token_alive(keys.ready(RUN, rid)), what="ready")
            pose = s.robots[s.index_of(rid)].pose
            captured = time.time() - 5.0              # five seconds before it joined
            _put(driver, keys.sense(RUN, rid), Sense(
                keys.WORLD, 400, captured, 400, 10.0, pose, (0.0, 0.0), False, 0.0, False, []),
                run_key)
            key = keys.sense(RUN, rid)
            wait_for(lambda: robot_side.rejected[key].get("stale") == 1, what="the replay refused")
            _put(driver, key, Sense(keys.WORLD, 600, time.time(), 600, 15.0, pose, (0.0, 0.0),
                                    False, 0.0, False, []), run_key)
            wait_for(lambda: states, what="its state of the world's sensing")
            assert [st.step for st in states] == [600]
            assert agent.step == 600 and agent.synced
        finally:
            _put(driver, keys.control(RUN), Control(keys.ORCHESTRATOR, 1, time.time(), "stop",
                                                    -1), run_key)
            robot.join(10.0)
    assert not robot.is_alive()
