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

Faults: everything received goes through the receiving shim (`faults.shim`): under faults a
robot measures with the sensing its link delivered and uses the neighbour states theirs did.
After a SIGSTOP/SIGCONT (the nemesis' freeze) it rejoins on a new session with its memory.
"""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from agent import control_law as law
from agent.reference import evaluate as reference_at
from faults.base import Link
from faults.schedule import FaultSchedule, VelocityHistory
from faults.shim import ReceiveShim
from protocol.wire import keys
from protocol.wire.admission import Admission, realtime_latest_step
from protocol.wire.messages import Command, Control, Round, Sense, State, Stats
from protocol.scenario.spec import Scenario
from protocol.shell import ORCHESTRATOR_GRACE_S, percentile, process_usage
from protocol.session.transport import LivelinessChange, Sample, Transport


LINK_SMOOTHING = 0.1
"""Weight of the newest sample in the per-neighbour moving averages (about 10 samples)."""


JOIN_NEIGHBOUR_GRACE_S = {"lockstep": 3.0, "realtime": 1.0}
"""A joining robot waits this long for its neighbours' tokens (some may be gone) once the world
and the orchestrator are there. Lockstep needs its neighbours connected before it is let back
(a state lost in transit would stall the step); realtime goes on with what arrives, and the
clock does not wait."""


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
                 realtime: bool, join: bool = False) -> None:
        self.s = s
        self.id = robot_id
        self.run = run
        self.t = transport
        self.realtime = realtime
        self.p = law.LawParams.from_scenario(s)
        spec = s.robots[s.index_of(robot_id)]
        self.z = spec.z
        self.is_leader = robot_id == s.leader
        self.neighbours = s.neighbours(robot_id)
        self.nbr_ids = [nid for nid, _ in self.neighbours]
        self.nbr_weight = [w for _, w in self.neighbours]
        self.exact = s.controller.neighbour_velocity == "exact"
        self.needed = {keys.WORLD, keys.ORCHESTRATOR, *self.nbr_ids}
        self.declare()
        self.alive: set[str] = set()
        self.departed: set[str] = set()   # neighbours whose token this robot saw go
        self.thawed = False        # set by the SIGCONT handler (`main_agent`)
        self.live: set[str] = set(s.robot_ids)   # the robots in this step (from the world)
        self.started = False
        self.start_wall: float | None = None
        self.admission = Admission(s.steps, s.controller.exact_max_rounds if self.exact else 1)
        # lockstep: whether this robot knows the step the run is at: from the start it is at
        # step -1 (the first sensing is step 0); a process that joins a running fleet learns
        # it from its first sensing (until then any step of the run is taken)
        self.synced = not join
        # state of the control loop
        self.previous = Result((0.0, 0.0), 0.0, 0.0)   # committed result of the last step
        self.current: Result | None = None               # latest round of the current step
        self.sense_msg: Sense | None = None             # the newest sensing (step clock, live)
        # what the robot measures: the sensing its link has delivered (stale or missing under
        # faults), through the sensor fault; before any, the configured start pose, no reading
        self.initial = Sense(keys.WORLD, 0, 0.0, -1, 0.0, spec.pose, (0.0, 0.0), False, 0.0,
                             False, [])
        self.measurement = self.initial
        self.first_step: int | None = None
        self.step = -1
        self.round = 0
        self.computed: tuple[int, int] = (-1, 0)          # (step, round) last computed
        self.states: dict[tuple[int, int], dict[str, State]] = {}
        self.latest_state: dict[str, State] = {}
        self.alpha: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 0.0)
        self.steps_done = 0
        self.stale_inputs = 0
        self.late_ticks = 0
        self.ages: list[float] = []
        self.sensed_at = 0.0
        self.link_age_ms = [0.0] * len(self.nbr_ids)     # moving averages per neighbour
        self.link_stale = [0.0] * len(self.nbr_ids)
        self.slot = {nid: i for i, nid in enumerate(self.nbr_ids)}
        # network faults (lockstep): which of each neighbour's states this robot holds
        self.faults = ReceiveShim(FaultSchedule.from_scenario(s), realtime)
        self.velocities = VelocityHistory()
        self.links = {nid: Link("state", nid, robot_id) for nid in self.nbr_ids}
        self.received: dict[str, dict[int, State]] = {nid: {} for nid in self.nbr_ids}
        self.sense_link = Link("sense", keys.WORLD, robot_id)
        self.senses: dict[int, Sense] = {}
        for what in ("dropped", "delayed", "stale_velocity", "corrupted", "sense_stale",
                     "sensor_noise", "sensor_dropout"):
            self.faults.count(what, 0)                    # reported even when zero
        self.history: dict[str, dict[int, State]] = {nid: {} for nid in self.nbr_ids}
        self.timing: dict[str, float] = {"sense_to_command_s": 0.0, "law_s": 0.0}

    def declare(self) -> None:
        """Publishers, subscriptions (exact keys only: own sensing, each neighbour's state, the
        world's rounds, control), liveliness watches and this robot's token, on `self.t`.
        Sequence numbers carry on across a rebuilt session."""
        t, run, rid, block = self.t, self.run, self.id, not self.realtime
        old = {name: getattr(self, name, None) for name in ("state_pub", "cmd_pub", "stats_pub")}
        self.state_pub = t.publisher(keys.state(run, rid), block)
        self.cmd_pub = t.publisher(keys.command(run, rid), block)
        self.stats_pub = t.publisher(keys.stats(run, rid), block)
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

    def rejoin_after_thaw(self, reopen: Callable[[], Transport], timeout: float) -> None:
        """After SIGSTOP/SIGCONT: the fleet dropped this robot when its lease ran out (the
        world waits for that before it goes on), so close the stale session and rejoin on a
        fresh one, the way a restarted robot joins: every declaration is made anew before the
        ready token tells the world to let it back in. The controller's memory (last velocity,
        transition state) is kept: that stale memory is what a freeze is about. Messages from
        before are dropped with the old session."""
        print(f"{self.id}: thawed after step {self.step}; rejoining on a new session",
              flush=True)
        began = time.monotonic()
        old = self.t
        old.close()
        self.t = reopen()
        self.t.close_deadline_s = old.close_deadline_s
        self.t.carry_counters_from(old)
        self.declare()
        self.alive = set()
        self.departed = set()
        self.thawed = False
        self.states.clear()
        self.latest_state.clear()
        for held in (*self.received.values(), *self.history.values()):
            held.clear()
        self.senses.clear()
        self.faults.restart()
        self.velocities = VelocityHistory()
        self.first_step = None
        self.synced = False
        self.wait_until_started(timeout, join=True)
        unseen = ", ".join(sorted(set(self.nbr_ids) - self.alive)) or "none"
        print(f"{self.id}: ready again after {time.monotonic() - began:.2f} s "
              f"(neighbours not seen: {unseen})", flush=True)

    def rejoin_or_stop(self, reopen: Callable[[], Transport] | None, timeout: float) -> None:
        """What either loop does when it finds it was thawed."""
        if reopen is None:
            raise Stop("continued after a freeze, with no way to rejoin")
        self.rejoin_after_thaw(reopen, timeout)

    # --- messages -----------------------------------------------------------------------------

    def handle(self, item: Sample | LivelinessChange | None) -> None:
        if self.thawed:             # before anything the stale session says (its peers are gone)
            raise Thawed()
        if item is None:
            return
        if isinstance(item, LivelinessChange):
            who = keys.last_chunk(item.key)
            if item.alive:
                self.alive.add(who)
                self.departed.discard(who)
                return
            if who in self.slot and not self.realtime and self.t.token_alive(item.key):
                return          # the token of an old session of a neighbour that is back
            self.alive.discard(who)
            if who in (keys.WORLD, keys.ORCHESTRATOR):
                raise Stop(f"{who} went away")
            if who in self.slot and not self.realtime:
                self.departed.add(who)
                self.try_compute()
            return
        if item.tag == "sense":
            msg = self.t.decode(item, Sense, keys.WORLD)
            if isinstance(msg, Sense) and self.admitted(item.key, msg.step, 1):
                self.ages.append(item.received - msg.sent)
                lost = self.faults and self.faults.corrupted(self.t, item, self.sense_link,
                                                             msg.step, Sense, keys.WORLD)
                if lost and self.realtime:
                    return
                self.on_sense(msg, content_lost=bool(lost))
        elif item.tag == "state":
            sender = keys.robot_of(item.key)
            msg = self.t.decode(item, State, sender)
            if isinstance(msg, State) and self.admitted(item.key, msg.step, msg.round):
                if self.faults and self.faults.corrupted(self.t, item, self.links[msg.sender],
                                                         msg.step, State, sender):
                    return
                age = item.received - msg.sent
                self.ages.append(age)
                slot = self.slot[msg.sender]
                self.link_age_ms[slot] += LINK_SMOOTHING * (age * 1e3 - self.link_age_ms[slot])
                self.on_state(msg)
        elif item.tag == "round":
            msg = self.t.decode(item, Round, keys.WORLD)
            if isinstance(msg, Round) and not self.realtime and \
                    self.admitted(item.key, msg.step, msg.round, ahead=0):
                self.on_round(msg)
        elif item.tag == "control":
            msg = self.t.decode(item, Control, keys.ORCHESTRATOR)
            if isinstance(msg, Control):
                if keys.ORCHESTRATOR not in self.alive:     # its one sender is not there
                    self.t.reject(item.key, "sender_absent")
                    return
                if msg.command not in ("start", "stop") or (
                        msg.command == "start" and self.started):
                    self.t.reject(item.key, "unexpected")
                    return
                if msg.command == "start":
                    self.started = True
                    self.start_wall = msg.sent
                elif msg.command == "stop":
                    raise Stop("stop requested")

    def admitted(self, key: str, step: int, round_: int, ahead: int = 1) -> bool:
        """Whether a message for (step, round) is one an honest sender can have sent now
        (`protocol.wire.admission`); if not, it is counted by reason and dropped. Lockstep: at most
        `ahead` steps past this robot's own step once it has one (a neighbour may have taken
        the next sensing first); realtime: the wall clock's period plus slack."""
        if self.realtime:
            latest = realtime_latest_step(self.t.now(), self.start_wall, self.s.dt)
        else:
            latest = self.step + ahead if self.synced else None
        reason = self.admission.admit(key, step, round_, latest)
        if reason is not None:
            self.t.reject(key, reason)
        return reason is None

    def on_sense(self, msg: Sense, content_lost: bool = False) -> None:
        """A sensing arrived. Realtime: through the fault shim. Lockstep: it is also the step
        clock and carries the membership, so it always starts step k; faults decide which
        sensing's content (pose, reading) the robot measures with (`measure`)."""
        if self.faults and self.realtime:
            self.faults.offer(msg, self.sense_link)
            self.release_due()
            return
        self.on_sense_delivered(msg, content_lost)

    def measure(self, msg: Sense, content_lost: bool) -> Sense:
        """Lockstep under faults: the newest sensing the link has delivered by this step, as
        the sensor fault leaves it."""
        k = msg.step
        if self.first_step is None:
            self.first_step = k
        if not content_lost:
            self.senses[k] = msg
        held = self.faults.held(self.sense_link, k, self.first_step)
        self.faults.count("sense_stale", held != k)
        for step in [m for m in self.senses if m < k - self.faults.horizon - 1 and m != held]:
            del self.senses[step]
        if held is None:
            return self.initial
        return self.faults.with_sensor_fault(self.sense_link, self.senses[held])

    def on_sense_delivered(self, msg: Sense, content_lost: bool = False) -> None:
        if msg.step <= self.step:
            self.t.reject(keys.sense(self.run, self.id), "stale")
            return
        if self.current is not None:            # commit the last round of the previous step
            self.previous = self.current
        self.current = None
        self.sense_msg = msg
        if not self.faults:
            self.measurement = msg
        elif self.realtime:
            self.measurement = self.faults.with_sensor_fault(self.sense_link, msg)
        else:
            self.measurement = self.measure(msg, content_lost)
        if self.start_wall is None:        # joined a running fleet: the world's tick grid
            self.start_wall = msg.sent - msg.step * self.s.dt
        before, self.live = self.live, set(msg.live)
        # a departure this robot saw counts only until the world's word on it: the world
        # leaves the neighbour out (it noticed too) or lets it back in (a rejoin)
        self.departed = {n for n in self.departed if n in self.live and n in before}
        if self.faults and not self.realtime:     # a lost neighbour sent nothing this step
            for nid in self.nbr_ids:
                if nid not in self.live:
                    self.faults.mark_unsent(self.links[nid], msg.step)
        self.sensed_at = time.perf_counter()
        self.step = msg.step
        self.synced = True
        x, y, theta = self.measurement.pose
        self.alpha = law.control_point(x, y, theta, self.p.d)
        if self.realtime:
            self.realtime_on_sense()
        else:
            self.round = 1
            self.publish_state(self.previous.alpha_dot, self.previous.h)
            self.try_compute()

    def on_state(self, msg: State) -> None:
        if self.faults and self.realtime:         # realtime faults: through the shim first
            self.faults.offer(msg, self.links[msg.sender])
            self.release_due()
            return
        self.on_state_delivered(msg)

    def release_due(self) -> None:
        """Realtime faults: apply the states whose (faulty) delivery time has come. A stale
        velocity fault swaps in the velocity of an older state from the same neighbour."""
        if not (self.faults and self.realtime):
            return
        for msg, link in self.faults.due():
            if isinstance(msg, Sense):
                self.on_sense_delivered(msg)
                continue
            self.history[msg.sender][msg.step] = msg
            age = self.faults.decide(link, msg.step).velocity_age_steps
            if age > 0:
                older = [m for m in self.history[msg.sender] if m <= msg.step - age]
                if older:
                    msg = replace(msg, alpha_dot=self.history[msg.sender][max(older)].alpha_dot)
            self.on_state_delivered(msg)
        for by_step in self.history.values():
            for step in [m for m in by_step if m < self.step - 64]:
                del by_step[step]

    def on_state_delivered(self, msg: State) -> None:
        if self.realtime:
            held = self.latest_state.get(msg.sender)
            if held is None or (msg.step, msg.round) >= (held.step, held.round):
                self.latest_state[msg.sender] = msg
            self.realtime_try_compute()
            return
        if self.faults:
            if msg.step not in self.received[msg.sender]:        # a copy is applied once
                self.received[msg.sender][msg.step] = msg
                decision = self.faults.decide(self.links[msg.sender], msg.step)
                self.faults.count("dropped", decision.drop)
                self.faults.count("delayed", decision.delay_steps > 0 and not decision.drop)
                self.faults.count("stale_velocity", decision.velocity_age_steps > 0)
            self.try_compute()
            return
        if (msg.step, msg.round) < (self.step, self.round):
            self.t.reject(keys.state(self.run, msg.sender), "stale")
            return
        self.states.setdefault((msg.step, msg.round), {})[msg.sender] = msg
        self.try_compute()

    def on_round(self, msg: Round) -> None:
        if msg.step != self.step or msg.round != self.round + 1 or self.current is None:
            self.t.reject(keys.world_round(self.run), "stale")
            return
        self.round = msg.round
        self.publish_state(self.current.alpha_dot, self.current.h)
        self.try_compute()

    def publish_state(self, alpha_dot: tuple[float, float], h: float) -> None:
        ax, ay, _, _ = self.alpha
        self.state_pub.put(State(self.id, self.state_pub.next_seq(), self.t.now(), self.step,
                                 self.round, (ax - self.z[0], ay - self.z[1]), alpha_dot, h))

    # --- the law --------------------------------------------------------------------------------

    def try_compute(self) -> None:
        """Lockstep: compute (step, round) once every neighbour's state for it is in."""
        if self.sense_msg is None or self.computed == (self.step, self.round):
            return
        if self.faults:
            self.try_compute_faulty()
            return
        got = self.states.get((self.step, self.round), {})
        active = [slot for slot, nid in enumerate(self.nbr_ids) if self.counted(nid)]
        if any(self.nbr_ids[slot] not in got for slot in active):
            return
        self.compute([got[self.nbr_ids[slot]] for slot in active], None,
                     [self.nbr_weight[slot] for slot in active])
        self.computed = (self.step, self.round)
        for key in [k for k in self.states if k <= (self.step, self.round)]:
            del self.states[key]

    def try_compute_faulty(self) -> None:
        """Under network faults each neighbour contributes the newest state its link has
        delivered by this step (`faults.schedule`), with the velocity the stale-velocity fault
        says; a neighbour with nothing delivered yet is left out. Wait until the held states
        have physically arrived."""
        k = self.step
        used: list[tuple[int, State, State]] = []
        for slot, nid in enumerate(self.nbr_ids):
            link = self.links[nid]
            held = self.faults.held(link, k, self.first_step or 0)
            if held is None or not self.counted(nid):
                continue
            state = self.received[nid].get(held)
            if state is None:
                return                      # sent, not here yet
            age = self.faults.decide(link, held).velocity_age_steps
            source = self.received[nid].get(self.velocities.source(link, held, age))
            used.append((slot, state, source if source is not None else state))
        self.compute([st for _, st, _ in used], [src.alpha_dot for _, _, src in used],
                     [self.nbr_weight[slot] for slot, _, _ in used])
        self.computed = (self.step, self.round)
        self._prune(k)

    def _prune(self, k: int) -> None:
        """Keep what a later step may still hold: the delay horizon, the newest delivered, and
        the velocities the stale-velocity fault may ask for (it picks among states already
        held)."""
        keep_from = k - self.faults.horizon - 1
        for nid, by_step in self.received.items():
            link = self.links[nid]
            # the one the link holds now (a neighbour that was away may come back to it)
            needed = set(self.velocities.used.get(link, [])) | {self.faults.holding(link)}
            for step in [m for m in by_step if m < keep_from and m not in needed]:
                del by_step[step]

    def compute(self, nbr_states: list[State], velocities: list[tuple[float, float]] | None = None,
                weights: list[float] | None = None) -> None:
        sense = self.sense_msg
        assert sense is not None
        reading = self.measurement
        started = time.perf_counter()
        ax, ay, c, s = self.alpha
        m, m_dot = reference_at(self.s.reference, sense.step * self.s.dt)
        ox, oy = law.reading_to_world(reading.obstacle[0], reading.obstacle[1], c, s)
        p = self.p
        velocities = velocities or [st.alpha_dot for st in nbr_states]
        out = law.robot_command(
            ax, ay, ax - self.z[0], ay - self.z[1], c, s,
            [st.alpha_v[0] for st in nbr_states], [st.alpha_v[1] for st in nbr_states],
            [vel[0] for vel in velocities], [vel[1] for vel in velocities],
            weights or self.nbr_weight, len(nbr_states), self.is_leader, m[0], m[1], m_dot[0],
            m_dot[1],
            ox, oy, reading.inside, reading.sigma, reading.valid, self.previous.tau,
            p.gamma, p.lam, p.k, p.d, p.ramp_rate, p.literal_transition, p.release_paper)
        alpha_dot_x, alpha_dot_y, v, omega, tau, h, _wanted = out
        if self.current is None:
            self.steps_done += 1
        self.current = Result((alpha_dot_x, alpha_dot_y), tau, h)
        for st in nbr_states:
            slot = self.slot[st.sender]
            stale = 1.0 if st.step < sense.step else 0.0
            self.link_stale[slot] += LINK_SMOOTHING * (stale - self.link_stale[slot])
        self.cmd_pub.put(Command(self.id, self.cmd_pub.next_seq(), self.t.now(), sense.step,
                                 self.round, v, omega, (alpha_dot_x, alpha_dot_y), tau, h, m,
                                 list(self.link_age_ms), list(self.link_stale)))
        done = time.perf_counter()
        self.timing["law_s"] += done - started
        self.timing["sense_to_command_s"] += done - self.sensed_at

    # --- loops ----------------------------------------------------------------------------------

    def wait_until_started(self, timeout: float, join: bool = False) -> None:
        """Until the orchestrator's start; a robot joining a running fleet (a restart) only
        waits until it is connected, then takes the next sensing the world sends it."""
        began = time.monotonic()
        deadline = began + timeout
        ready_declared = False
        core = {keys.WORLD, keys.ORCHESTRATOR}
        core_since: float | None = None
        while not (ready_declared if join else self.started):
            now = time.monotonic()
            if keys.ORCHESTRATOR not in self.alive and now - began > ORCHESTRATOR_GRACE_S:
                raise Stop(f"the orchestrator is not there (not seen in "
                           f"{ORCHESTRATOR_GRACE_S:.0f} s)")
            if now > deadline:
                missing = sorted(self.needed - self.alive)
                raise Stop(f"not started after {timeout:.0f} s (not connected: "
                           f"{', '.join(missing) or 'none'})")
            if core_since is None and core <= self.alive:
                core_since = now
            # a joining robot's neighbours may be gone: wait for them only a grace period
            neighbours_done = self.needed <= self.alive or (
                join and core_since is not None and now - core_since > JOIN_NEIGHBOUR_GRACE_S[
                    "realtime" if self.realtime else "lockstep"])
            if not ready_declared and core <= self.alive and neighbours_done:
                self.t.declare_token(keys.ready(self.run, self.id))
                ready_declared = True
            self.handle(self.t.poll(0.05))

    def run_lockstep(self, reopen: Callable[[], Transport] | None = None,
                     join_timeout: float = 60.0) -> None:
        while True:
            try:
                self.handle(self.t.poll(1.0))
            except Thawed:
                self.rejoin_or_stop(reopen, join_timeout)

    def run_realtime(self, reopen: Callable[[], Transport] | None = None,
                     join_timeout: float = 60.0) -> None:
        """React to sensing as it arrives (the world ticks every dt); fall back to the latest
        neighbour states at 3/4 of the period if some are not in by then. A robot that joined
        a running fleet takes the world's tick grid from its first sensing; after a freeze it
        rejoins on a new session and goes on at the current period."""
        dt = self.s.dt
        while self.start_wall is None:      # joined a running fleet: until its first sensing
            self.handle(self.t.poll(0.05))
        t0 = time.monotonic() - (self.t.now() - self.start_wall)
        k = max(0, int((time.monotonic() - t0) / dt))
        while True:
            try:
                k = self.realtime_period(k, t0, dt)
            except Thawed:
                self.rejoin_or_stop(reopen, join_timeout)
                k = max(k + 1, int((time.monotonic() - t0) / dt))

    def realtime_period(self, k: int, t0: float, dt: float) -> int:
        """Period k: take messages until 3/4 of it, then compute with the latest states if
        this period's sensing is not answered yet. Returns the next period to run."""
        deadline = t0 + (k + 0.75) * dt
        while (remaining := deadline - time.monotonic()) > 0:
            due = self.faults.next_due()
            wait = remaining if due is None else max(0.0, min(remaining, due - time.monotonic()))
            self.handle(self.t.poll(wait))
            self.release_due()
        if time.monotonic() - deadline > 0.25 * dt:
            self.late_ticks += 1
        if self.sense_msg is not None and self.computed[0] < self.sense_msg.step:
            active = self.realtime_neighbours()
            if all(n in self.latest_state for n in active):
                self.stale_inputs += 1
                self.compute([self.latest_state[n] for n in active], None,
                             [self.nbr_weight[self.slot[n]] for n in active])
                self.computed = (self.sense_msg.step, 1)
        return max(k + 1, int((time.monotonic() - t0) / dt))

    def counted(self, nid: str) -> bool:
        """Lockstep: a neighbour this step waits for: one the world counts in (`live`) that
        has not left since (a neighbour lost in the middle of a step, its host gone with it,
        would otherwise stall the step; a planned loss lands between steps, where the
        world's `live` already leaves it out)."""
        return nid in self.live and nid not in self.departed

    def realtime_neighbours(self) -> list[str]:
        """Realtime: the neighbours to wait for are those the world counts in (`live`) whose
        liveliness token this robot itself still sees: a neighbour whose lease ran out is left
        out at once, without waiting for the world's word. (Lockstep takes the membership
        from the world alone, so that every process agrees on the step it changes.)"""
        return [n for n in self.nbr_ids if n in self.live and n in self.alive]

    def realtime_on_sense(self) -> None:
        """New sensing: publish the state for this period at once, then compute if every
        neighbour's state for this period is already in."""
        self.round = 1
        self.publish_state(self.previous.alpha_dot, self.previous.h)
        self.realtime_try_compute()

    def realtime_try_compute(self) -> None:
        sense = self.sense_msg
        if sense is None or self.computed[0] >= sense.step:
            return
        active = self.realtime_neighbours()
        held = [self.latest_state.get(n) for n in active]
        if all(st is not None and st.step >= sense.step for st in held):
            self.compute(held, None, [self.nbr_weight[self.slot[n]] for n in active])  # type: ignore[arg-type]
            self.computed = (sense.step, 1)

    def stats(self) -> dict[str, Any]:
        ages = sorted(self.ages) or [0.0]
        return {**process_usage(), "process": self.id, "steps": self.steps_done,
                "realtime": self.realtime,
                "stale_inputs": self.stale_inputs, "late_ticks": self.late_ticks,
                "timing": self.timing,
                "faults_on_received": self.faults.stats(),
                "message_age_ms": {"p50": percentile(ages, 50) * 1e3,
                                   "p99": percentile(ages, 99) * 1e3},
                **self.t.counters()}

    def publish_stats(self) -> None:
        self.stats_pub.put(Stats(self.id, self.stats_pub.next_seq(), self.t.now(),
                                 json.dumps(self.stats())))


def main_agent(s: Scenario, robot_id: str, run: str, transport: Transport, realtime: bool,
               start_timeout: float, join: bool = False,
               reopen: Callable[[], Transport] | None = None) -> int:
    """`reopen()` opens a fresh session like `transport` (for the rejoin after a freeze)."""
    agent = Agent(s, robot_id, run, transport, realtime, join)

    def on_continue(_signum: int, _frame: object) -> None:
        agent.thawed = True        # acted on in the loop, before the next inbox item
    signal.signal(signal.SIGCONT, on_continue)
    try:
        try:
            agent.wait_until_started(start_timeout, join)
            (agent.run_realtime if realtime else agent.run_lockstep)(reopen, start_timeout)
        except Stop as why:
            reason = str(why)
        except Thawed:
            reason = "continued after a freeze before the start"
        agent.publish_stats()
    finally:
        if agent.t is not transport:       # the session opened for a rejoin is this one's
            agent.t.close()
    print(f"{robot_id}: stopped after {agent.steps_done} steps ({reason})", flush=True)
    # The stop and the world's leaving come over different links, in either order: having
    # computed the last step, either is a normal end.
    finished = agent.computed[0] >= s.steps - 1
    return 0 if reason == "stop requested" or finished else 1
