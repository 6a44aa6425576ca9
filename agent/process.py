"""The robot process: one per robot, knowing only what it senses and what its neighbours say.

Per step k (lockstep):
1. `sense(k)` from the world: its pose and nearest obstacle (robot frame);
2. it publishes `state(k, round 1)`: alpha_v at step k and the alpha_dot it computed at step k-1
   (`delayed`, as the paper does: docs/decisions.md D5);
3. once every neighbour's `state(k, 1)` is in, it runs the law and publishes `cmd(k, 1)`.
With exact neighbour velocities the world may ask for more rounds: on `round(k, r)` it
publishes `state(k, r)` with its round r-1 velocity and computes `cmd(k, r)` again.

Realtime: the world ticks every dt of wall time. A robot publishes its state as soon as its
sensing for a period arrives and computes as soon as every neighbour's state for that period is
in; if some are still missing at three quarters of the period it computes with the latest ones
it has (latest value wins) and counts the period as having stale inputs. Message ages are
counted too.

One loop for both clocks (`loop`): receive (decode, admit, the receiving stage's verdict) ->
inputs ready? (the clock, `agent.clock`, and the inputs it holds, `protocol.rules.inputs`) -> law ->
publish. Faults act in the receiving stage (`faults.receiving_stage`): under faults a robot measures with
the sensing its link delivered and uses the neighbour states theirs did. After a SIGSTOP/SIGCONT
(the nemesis' freeze) it rejoins on a new session with its memory.
"""

from __future__ import annotations

import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from model import law
from agent.clock import LockstepRobotClock, RealtimeRobotClock
from model.reference import evaluate as reference_at
from agent.link_health import LinkHealth
from agent.thaw import ThawWatch
from faults.base import Link
from faults.receiving_stage import ReceivingStage
from protocol.wire import keys
from protocol.wire.admission import Admission, control_verdict
from protocol.wire.messages import Command, Control, Round, Sense, State, Stats
from protocol.scenario.spec import Scenario
from protocol.shell import ORCHESTRATOR_GRACE_S, cpu_s, process_usage
from protocol.session.transport import LivelinessChange, Sample, Transport
from protocol.rules.control_point import control_point
from protocol.rules.sizes import fault_schedule
from protocol.rules.inputs import Inputs, LockstepInputs, RealtimeInputs

Clock = LockstepRobotClock | RealtimeRobotClock


JOIN_CLOCK_MARGIN_S = 0.05
"""How much earlier than a restarted robot's start its first sensing may say it was sent:
the clocks of two hosts agree to a few milliseconds (`orchestrator.hosts.client.ClockOffset`)."""



THAW_CHECK_S = 0.25
"""With turns where messages are delivered: how often the loop looks for a thaw itself (when
no message comes to notice it first; a freeze lasts at least a Zenoh lease, 2 s). Each look
wakes the robot's own thread, which costs a robot among many its caches: at 0.05 s that was
20 wake-ups a second per robot, more than the realtime deadlines it still wakes for."""



class Stop(Exception):
    """The run is over for this robot (stop, or the world or orchestrator went away)."""


class Thawed(Exception):
    """The process was continued after a SIGSTOP (the nemesis' freeze)."""


@dataclass
class Result:
    alpha_dot: tuple[float, float]
    tau: float
    h: float


class Agent:
    def __init__(self, s: Scenario, robot_id: str, run: str, transport: Transport,
                 clock: Clock, stage: ReceivingStage, join: bool = False) -> None:
        """`clock`: lockstep or realtime (`agent.clock`); `stage`: the receiving stage the
        messages pass through (faults act there)."""
        self.scenario = s
        self.id = robot_id
        self.run = run
        self.transport = transport
        self.clock = clock
        self.law = law.RobotLaw(s, robot_id)     # `model.law`: plain Python here
        self.sessions = 0       # new sessions opened after thaws (`keys.rejoined`)
        spec = s.robots[s.index_of(robot_id)]
        self.neighbours = s.neighbours(robot_id)
        self.nbr_ids = [nid for nid, _ in self.neighbours]
        self.slot = {nid: i for i, nid in enumerate(self.nbr_ids)}
        self.state_senders = {keys.state(run, nid): nid for nid in self.nbr_ids}
        """Each subscribed state key's sender (the robot subscribes to these keys only)."""
        exact = s.controller.neighbour_velocity == "exact"
        self.needed = {keys.WORLD, keys.ORCHESTRATOR, *self.nbr_ids}
        self.declare()
        self.alive: set[str] = set()
        self.control_seq = 0            # the last control message taken (each once, in order)
        self.departed: set[str] = set()   # neighbours whose token this robot saw go
        self.thaw = ThawWatch()
        self.lost: frozenset[str] = frozenset()   # counted out of this step (by the world)
        self.started = False
        self.start_wall: float | None = None
        self.admission = Admission(s.steps, s.controller.exact_max_rounds if exact else 1)
        # lockstep: whether this robot knows the step the run is at: from the start it is at
        # step -1 (the first sensing is step 0); a process that joins a running fleet learns
        # it from its first sensing (until then any step of the run is taken)
        self.synced = not join
        self.join_floor: float | None = transport.now() - JOIN_CLOCK_MARGIN_S if join else None
        """A robot joining a running fleet: the earliest `sent` its first sensing may carry (a
        restarted process: when it began, less a clock margin; a thawed one: just after the
        last sensing it took before its freeze): the world sends it nothing before, so an
        older one is a capture put again (its steps are unknown to it yet)."""
        # state of the control loop
        self.previous = Result((0.0, 0.0), 0.0, 0.0)   # committed result of the last step
        self.current: Result | None = None               # latest round of the current step
        self.sense_msg: Sense | None = None             # the newest sensing (step clock, live)
        self.measurement: Sense | None = None           # what the robot measures with
        self.step = -1
        self.round = 0
        self.computed: tuple[int, int] = (-1, 0)          # (step, round) last computed
        self.alpha: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 0.0)
        self.steps_done = 0
        self.sensed_at = 0.0
        self.health = LinkHealth(self.slot)
        self.stage = stage
        self.faulty = bool(stage)   # without faults the stage passes every message as it is
        self.links = {nid: Link("state", nid, robot_id) for nid in self.nbr_ids}
        self.sense_link = Link("sense", keys.WORLD, robot_id)
        # before any sensing is delivered: the configured start pose, no reading
        initial = Sense(keys.WORLD, 0, 0.0, -1, 0.0, spec.pose, (0.0, 0.0), False, 0.0, False, [])
        self.inputs: LockstepInputs | RealtimeInputs = clock.make_inputs(
            robot_id, self.neighbours, stage, initial)
        for what in ("dropped", "delayed", "stale_velocity", "corrupted", "sense_stale",
                     "sensor_noise", "sensor_dropout"):
            self.stage.count(what, 0)                    # reported even when zero
        self.timing: dict[str, float] = {"sense_to_command_s": 0.0, "law_s": 0.0}
        self.loop_cpu_s = 0.0           # the CPU time the loop took, every thread
        self.receivers: dict[str, Callable[[Sample], None]] = {
            "sense": self.receive_sense, "state": self.receive_state,
            "round": self.receive_round, "control": self.receive_control}

    def declare(self) -> None:
        """Publishers, subscriptions (exact keys only: own sensing, each neighbour's state, the
        world's rounds, control), liveliness watches and this robot's token, on `self.transport`.
        Sequence numbers carry on across a rebuilt session."""
        t, run, rid, block = self.transport, self.run, self.id, self.clock.blocking
        old = {name: getattr(self, name, None) for name in ("state_pub", "cmd_pub", "stats_pub")}
        self.state_pub = t.publisher(keys.state(run, rid), block)
        self.cmd_pub = t.publisher(keys.command(run, rid), block)
        self.stats_pub = t.publisher(keys.stats(run, rid), True)   # one, at the end: never dropped
        for name, pub in old.items():
            if pub is not None:
                getattr(self, name).seq = pub.seq
        t.subscribe(keys.sense(run, rid), "sense")
        for nid in self.nbr_ids:
            t.subscribe(keys.state(run, nid), "state")
        t.subscribe(keys.world_round(run), "round")
        t.subscribe(keys.control(run), "control")
        for who in self.needed:
            t.watch_liveliness(keys.alive(run, who))
        t.declare_token(keys.alive(run, rid))

    # --- receive ------------------------------------------------------------------------------

    def handle(self, item: Sample | LivelinessChange | None) -> None:
        """One inbox item, then whatever the receiving stage's delay line releases."""
        if self.thaw.was_continued():   # before anything the stale session says (its peers are gone)
            raise Thawed()
        if isinstance(item, LivelinessChange):
            self.on_liveliness(item)
        elif item is not None:
            self.receivers[item.tag](item)
        if not self.faulty:
            return
        for msg, link in self.stage.due():
            if isinstance(msg, Sense):
                self.on_sense(msg)
            else:
                self.inputs.offer(msg, (self.step, self.round), link)

    def on_liveliness(self, item: LivelinessChange) -> None:
        who = keys.last_chunk(item.key)
        if item.alive:
            self.alive.add(who)
            self.departed.discard(who)
            return
        if self.asks_before_believing(who) and (
                self.transport.token_alive(item.key) if item.back is None else item.back):
            return          # the token of an old session of a neighbour that is back, or a
            # drop seen by this robot's new session (after a thaw) of a token still up
        self.alive.discard(who)
        if who in (keys.WORLD, keys.ORCHESTRATOR):
            raise Stop(f"{who} went away")
        if self.is_departure(who):
            self.departed.add(who)

    def is_departure(self, who: str) -> bool:
        """Whether the token of `who` going means a neighbour left in the middle of a step."""
        return who in self.slot and self.clock.watches_departures

    def asks_before_believing(self, who: str) -> bool:
        """Whether a drop of `who`'s token is checked with Zenoh before it is acted on: a
        neighbour's (its old session's token may go after its new one came), and the world's
        and the orchestrator's, which end this robot: a thawed robot's new session was seen
        to report the world's token dropped just after its rejoin while it was up (a lockstep
        run then stalled on the robot that left)."""
        return who in (keys.WORLD, keys.ORCHESTRATOR) or self.is_departure(who)

    def receive_sense(self, item: Sample) -> None:
        msg = self.transport.decode(item, Sense, keys.WORLD)
        if not isinstance(msg, Sense):
            return
        if not self.synced and self.join_floor is not None and msg.sent < self.join_floor:
            self.transport.reject(item.key, "stale")      # from before this robot (re)joined
            return
        if not self.admitted(item, msg.step, 1):
            return
        self.health.message(item.received - msg.sent)
        if not self.faulty:           # the stage passes it as it is
            self.on_sense(msg)
            return
        verdict = self.stage.receive(
            msg, item.payload, self.sense_link,
            lambda raw: self.transport.verdict(raw, Sense, keys.WORLD, item.key))
        if verdict.rejected is not None:
            self.transport.reject(item.key, verdict.rejected)
        if verdict.arrived:           # lockstep: the step clock, even with its content lost
            self.on_sense(msg, verdict.content_lost)

    def receive_state(self, item: Sample) -> None:
        sender = self.state_senders[item.key]
        msg = self.transport.decode(item, State, sender)
        if not isinstance(msg, State) or not self.admitted(item, msg.step, msg.round):
            return
        arrived = True
        if self.faulty:
            verdict = self.stage.receive(
                msg, item.payload, self.links[sender],
                lambda raw: self.transport.verdict(raw, State, sender, item.key))
            if verdict.rejected is not None:
                self.transport.reject(item.key, verdict.rejected)
            if verdict.content_lost:
                return
            arrived = verdict.arrived
        self.health.message(item.received - msg.sent, sender)
        if not arrived:        # held by the delay line: `handle` takes it when due
            return
        reason = self.inputs.offer(msg, (self.step, self.round))
        if reason is not None:
            self.transport.reject(item.key, reason)

    def receive_round(self, item: Sample) -> None:
        msg = self.transport.decode(item, Round, keys.WORLD)
        if not isinstance(msg, Round) or not self.clock.takes_rounds or \
                not self.admitted(item, msg.step, msg.round, ahead=0):
            return
        if msg.step != self.step or msg.round != self.round + 1 or self.current is None:
            self.transport.reject(item.key, "stale")
            return
        self.round = msg.round
        self.publish_state(self.current.alpha_dot, self.current.h)

    def receive_control(self, item: Sample) -> None:
        msg = self.transport.decode(item, Control, keys.ORCHESTRATOR)
        if not isinstance(msg, Control):
            return
        reason = control_verdict(msg.command, sender_present=keys.ORCHESTRATOR in self.alive,
                                 started=self.started, seq=msg.seq, last_seq=self.control_seq)
        if reason is not None:
            self.transport.reject(item.key, reason)
            return
        self.control_seq = msg.seq
        if msg.command == "start":
            self.started = True
            self.start_wall = msg.sent
        elif msg.command == "stop":
            raise Stop("stop requested")

    def admitted(self, item: Sample, step: int, round_: int, ahead: int = 1) -> bool:
        """Whether a message for (step, round) is one an honest sender can have sent by the
        time it came (`protocol.wire.admission`, up to the clock's latest step); if not, it is
        counted by reason and dropped."""
        reason = self.admission.admit(item.key, step, round_,
                                      self.clock.latest_allowed(self, ahead, item.received))
        if reason is not None:
            self.transport.reject(item.key, reason)
        return reason is None

    def on_sense(self, msg: Sense, content_lost: bool = False) -> None:
        """A sensing was delivered: it starts its step (the world's membership comes with it);
        the robot measures with what its link has delivered (`protocol.rules.inputs`), publishes its
        state for round 1 and waits for its inputs."""
        if msg.step <= self.step:
            self.transport.reject(keys.sense(self.run, self.id), "stale")
            return
        if self.current is not None:            # commit the last round of the previous step
            self.previous = self.current
        self.current = None
        self.sense_msg = msg
        self.measurement = self.inputs.measurement(msg, content_lost,
                                                   self.stage.with_sensor_fault)
        if self.start_wall is None:        # joined a running fleet: the world's tick grid
            self.start_wall = msg.sent - msg.step * self.scenario.dt
        before, self.lost = self.lost, frozenset(msg.lost)
        # a departure this robot saw counts only until the world's word on it: the world
        # leaves the neighbour out (it noticed too) or lets it back in (a rejoin)
        if self.departed:
            self.departed = {n for n in self.departed
                             if n not in self.lost and n not in before}
        if self.lost:
            self.inputs.absent_senders([n for n in self.nbr_ids if n in self.lost], msg.step)
        self.sensed_at = time.monotonic()     # the realtime clock compares it with its deadline
        self.step = msg.step
        self.synced = True
        x, y, theta = self.measurement.pose
        self.alpha = control_point(x, y, theta, self.law.gains.d)
        self.round = 1
        self.publish_state(self.previous.alpha_dot, self.previous.h)

    def publish_state(self, alpha_dot: tuple[float, float], h: float) -> None:
        ax, ay, _, _ = self.alpha
        self.state_pub.put(State(self.id, self.state_pub.next_seq(), self.transport.now(), self.step,
                                 self.round, (ax - self.law.offset[0], ay - self.law.offset[1]),
                                 alpha_dot, h))

    # --- the law ------------------------------------------------------------------------------

    # --- the clock's port ----------------------------------------------------------------------

    def next_due(self) -> float | None:
        return self.stage.next_due()

    def now(self) -> float:
        return self.transport.now()

    def take_one(self, timeout: float) -> None:
        self.handle(self.transport.poll(timeout))

    def pending(self) -> bool:
        """A sensing has come whose (step, round) is not computed yet."""
        return self.sense_msg is not None and self.computed != (self.step, self.round)

    def compute(self, inputs: Inputs) -> None:
        """The law on this step's inputs, and the command published."""
        sense, reading = self.sense_msg, self.measurement
        assert sense is not None and reading is not None
        started = time.perf_counter()
        m, m_dot = reference_at(self.scenario.reference, sense.step * self.scenario.dt)
        nbr = inputs.states
        alpha_dot_x, alpha_dot_y, v, omega, tau, h, _wanted = self.law.command(
            self.alpha, reading.obstacle, reading.inside, reading.sigma, reading.valid,
            [st.alpha_v for st in nbr], inputs.velocities, inputs.weights, m, m_dot,
            self.previous.tau)
        if self.current is None:
            self.steps_done += 1
        self.current = Result((alpha_dot_x, alpha_dot_y), tau, h)
        self.computed = (self.step, self.round)
        for st in nbr:
            self.health.used(st.sender, st.step < sense.step)
        self.cmd_pub.put(Command(self.id, self.cmd_pub.next_seq(), self.transport.now(), sense.step,
                                 self.round, v, omega, (alpha_dot_x, alpha_dot_y), tau, h, m,
                                 list(self.health.age_ms), list(self.health.stale)))
        done = time.perf_counter()
        self.timing["law_s"] += done - started
        self.timing["sense_to_command_s"] += time.monotonic() - self.sensed_at

    # --- the loop -----------------------------------------------------------------------------

    def turn(self, item: Sample | LivelinessChange | None) -> None:
        """One pass of the loop: receive -> inputs ready? -> law -> publish."""
        self.handle(item)
        inputs = self.clock.inputs(self)
        if inputs is not None:
            self.compute(inputs)


def publish_stats(agent: Agent) -> None:
    """The robot's statistics, once, at its end (the orchestrator puts them in stats.json)."""
    body = {**process_usage(), "process": agent.id, "steps": agent.steps_done,
            "loop_cpu_s": agent.loop_cpu_s, "realtime": agent.clock.realtime,
            "stale_inputs": agent.clock.stale_inputs, "late_ticks": agent.clock.late_ticks,
            "timing": agent.timing, "faults_on_received": agent.stage.stats(),
            "message_age_ms": agent.health.age_percentiles_ms(), **agent.transport.counters()}
    agent.stats_pub.put(Stats(agent.id, agent.stats_pub.next_seq(), agent.transport.now(),
                              json.dumps(body)))


# --- the process around the robot's step --------------------------------------------------


def wait_until_started(agent: Agent, timeout: float, join: bool = False) -> None:
    """Until the orchestrator's start; a robot joining a running fleet (a restart) only
    waits until it is connected, then takes the next sensing the world sends it. `timeout`
    bounds the wait to be ready; a ready robot waits for the start while its orchestrator
    is there (a run held before its start, `fleet run --hold`)."""
    began = time.monotonic()
    deadline = began + timeout
    ready_declared = False
    core = {keys.WORLD, keys.ORCHESTRATOR}
    core_since: float | None = None
    while not (ready_declared if join else agent.started):
        now = time.monotonic()
        if keys.ORCHESTRATOR not in agent.alive and now - began > ORCHESTRATOR_GRACE_S:
            raise Stop(f"the orchestrator is not there (not seen in "
                       f"{ORCHESTRATOR_GRACE_S:.0f} s)")
        if not ready_declared and now > deadline:   # once ready: as long as it is held
            missing = sorted(agent.needed - agent.alive)
            raise Stop(f"not started after {timeout:.0f} s (not connected: "
                       f"{', '.join(missing) or 'none'})")
        if core_since is None and core <= agent.alive:
            core_since = now
        # a joining robot's neighbours may be gone: wait for them only a grace period
        neighbours_done = agent.needed <= agent.alive or (
            join and core_since is not None and now - core_since > agent.clock.join_grace_s)
        if not ready_declared and core <= agent.alive and neighbours_done:
            agent.transport.declare_token(keys.ready(agent.run, agent.id))
            ready_declared = True
        agent.handle(agent.transport.poll(0.05))


def rejoin_after_thaw(agent: Agent, reopen: Callable[[], Transport], timeout: float) -> None:
    """After SIGSTOP/SIGCONT: the fleet dropped this robot when its lease ran out (the
    world waits for that before it goes on), so close the stale session and rejoin on a
    fresh one, the way a restarted robot joins: every declaration is made anew before the
    ready token tells the world to let it back in. The controller's memory (last velocity,
    transition state) is kept: that stale memory is what a freeze is about. Messages from
    before are dropped with the old session."""
    print(f"{agent.id}: thawed after step {agent.step}; rejoining on a new session",
          flush=True)
    began = time.monotonic()
    # the world may send the step it lets this robot back at before the new session is
    # ready (a lockstep thaw is let back at its event's step): any sensing after the last
    # one taken is honest
    if agent.sense_msg is not None:
        agent.join_floor = math.nextafter(agent.sense_msg.sent, math.inf)
    old = agent.transport
    old.close()
    agent.transport = reopen()
    agent.transport.close_deadline_s = old.close_deadline_s
    agent.transport.carry_counters_from(old)
    agent.declare()
    agent.alive = set()
    agent.departed = set()
    agent.thaw.rejoined()
    agent.inputs.restart()
    agent.stage.restart()
    agent.synced = False
    wait_until_started(agent, timeout, join=True)
    agent.sessions += 1
    agent.transport.declare_token(keys.rejoined(agent.run, agent.id, agent.sessions))
    unseen = ", ".join(sorted(set(agent.nbr_ids) - agent.alive)) or "none"
    print(f"{agent.id}: ready again after {time.monotonic() - began:.2f} s "
          f"(neighbours not seen: {unseen})", flush=True)


def rejoin_or_stop(agent: Agent, reopen: Callable[[], Transport] | None, timeout: float) -> None:
    """What the loop does when it finds it was thawed."""
    if reopen is None:
        raise Stop("continued after a freeze, with no way to rejoin")
    rejoin_after_thaw(agent, reopen, timeout)


def loop(agent: Agent, reopen: Callable[[], Transport] | None = None,
        join_timeout: float = 60.0) -> None:
    """`turn` on every message, until stopped; the clock says how long to wait and when
    the inputs are ready. A thawed robot rejoins and goes on. On a `direct` session the
    turns run where Zenoh delivers the messages (`turn_where_delivered`)."""
    cpu_from = cpu_s()
    try:
        agent.clock.begin(agent)
        while True:
            try:
                if agent.transport.direct:
                    turn_where_delivered(agent)         # returns only by raising
                else:
                    agent.turn(None)     # the inputs may all have come before the start
                    while True:
                        agent.turn(agent.transport.poll(agent.clock.wait_s(agent)))
            except Thawed:
                rejoin_or_stop(agent, reopen, join_timeout)
                agent.clock.resume(agent)
    finally:
        agent.loop_cpu_s = cpu_s() - cpu_from


def turn_where_delivered(agent: Agent) -> None:
    """The same turns, each in the thread that delivers its message (Zenoh's network
    thread: no hop to this one and no wake-up per message), one at a time. This thread
    takes the liveliness changes (it may have to ask Zenoh about one, which a handler
    must not), waits for the turn that ends the run (`Stop`, or any error) and re-raises
    it here, and looks for a thaw that no message has come to notice. Delivery goes back
    to the inbox before anything is raised: a rejoin closes this session, which waits for
    callbacks in progress."""
    ended: list[BaseException] = []
    done = threading.Event()

    def deliver(item: Sample | LivelinessChange | None) -> None:
        if ended:
            return
        try:
            agent.turn(item)
        except BaseException as why:    # noqa: B902 (handed to the main thread)
            ended.append(why)
            done.set()

    agent.transport.deliver_to(deliver)
    # A turn with no message first: a robot whose start came after its sensing and every
    # neighbour's state of step 0 (they come from other senders, in any order) has taken
    # them all while waiting for the start, and no further message would come to compute.
    agent.transport.run_locked(lambda: deliver(None))
    try:
        while not done.is_set():
            if agent.thaw.thawed:
                ended.append(Thawed())
                break
            wait = agent.clock.wait_s(agent)
            change = agent.transport.poll(min(wait, THAW_CHECK_S))  # liveliness stays in the inbox
            if isinstance(change, LivelinessChange):
                if not change.alive and agent.asks_before_believing(keys.last_chunk(change.key)):
                    # asked here, not in the handler: the reply comes through the
                    # network thread, which may be waiting for the handler's lock
                    change = replace(change, back=agent.transport.token_alive(change.key))
                agent.transport.run_locked(lambda: deliver(change))
            elif wait <= THAW_CHECK_S:
                # the clock's wait ran out (a realtime deadline, a delayed message due)
                # with no message to take the turn: this thread takes it
                agent.transport.run_locked(lambda: deliver(None))
    finally:
        agent.transport.deliver_to(None)
    raise ended[0]


def main_agent(s: Scenario, robot_id: str, run: str, transport: Transport, realtime: bool,
               start_timeout: float, join: bool = False,
               reopen: Callable[[], Transport] | None = None) -> int:
    """`reopen()` opens a fresh session like `transport` (for the rejoin after a freeze)."""
    clock: Clock = RealtimeRobotClock(s.dt) if realtime else LockstepRobotClock()
    stage = ReceivingStage(fault_schedule(s), realtime)
    agent = Agent(s, robot_id, run, transport, clock, stage, join)

    def on_continue(_signum: int, _frame: object) -> None:
        agent.thaw.thawed = True   # acted on in the loop, before the next inbox item
    signal.signal(signal.SIGCONT, on_continue)
    continue_fd, wake_in = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
    agent.thaw.listen(continue_fd)
    os.set_blocking(wake_in, False)
    signal.set_wakeup_fd(wake_in, warn_on_full_buffer=False)
    try:
        try:
            wait_until_started(agent, start_timeout, join)
            loop(agent, reopen, start_timeout)
        except Stop as why:
            reason = str(why)
        except Thawed:
            reason = "continued after a freeze before the start"
        publish_stats(agent)
    finally:
        if agent.transport is not transport:       # the session opened for a rejoin is this one's
            agent.transport.close()
    print(f"{robot_id}: stopped after {agent.steps_done} steps ({reason})", flush=True)
    # The stop and the world's leaving come over different links, in either order: having
    # computed the last step, either is a normal end.
    finished = agent.computed[0] >= s.steps - 1
    return 0 if reason == "stop requested" or finished else 1
