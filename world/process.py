"""The world process: ground truth, sensing, integration, recording.

It owns the robots' true poses. Each step it publishes every robot's sensing (its pose, as
odometry or motion capture would give it, and its nearest obstacle, other robots included),
collects their commands, saturates and integrates them, and records the trajectory. It writes
`trajectory.npz` in the `fleet sim` format when the run ends.

Clocks:
* lockstep: step k+1 starts only when every robot's command for step k has arrived (with exact
  neighbour velocities, the world also runs the exchange rounds: it asks for another round
  until no follower's velocity changed by more than the tolerance);
* realtime: a tick every dt of wall time; the latest command of each robot is applied, and late
  or missing commands are counted.

One loop for both clocks (`World.loop`): process faults -> sensing out -> collect the commands
(the clock, `world.clock`) -> integrate -> frame. Commands pass through the receiving stage
(`faults.shim`), which returns a verdict on each.

Process faults: the world asks the orchestrator's nemesis for each planned event (in lockstep it
waits at that step until it has happened), keeps a lost robot's body under the loss policy
(`protocol.rules.membership`), names it in every sensing's `lost` list, reports a disconnected
graph and lets a restarted or thawed robot back on its ready token.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from protocol.wire import keys
from protocol.rules import control_point as rules_control_point
from protocol.wire.admission import Admission, control_verdict
from protocol.wire.messages import Command, Control, Frame, NemesisOp, Progress, Sense, Stats
from protocol.scenario.connectivity import graph_components
from protocol.scenario.spec import ProcessEvent, Scenario
from protocol.atomic_files import write_json, write_npz
from protocol.journal import JournalWriter
from protocol.shell import (ORCHESTRATOR_GRACE_S, cpu_s, deferred_interrupts,
                            failed_log_writes, process_usage)
from protocol.session.transport import LivelinessChange, Sample, Transport
from faults.base import Link
from faults.schedule import FaultSchedule
from faults.shim import ReceiveShim
from protocol.rules.membership import STOP, LossPolicy, Membership, is_leaving
from protocol.rules.steps import step_of
from protocol.rules.trajectory import trajectory_arrays
from world import compiled, kinematics, sensing
from world.clock import LockstepClock, RealtimeClock

Clock = LockstepClock | RealtimeClock

STOP_WAIT_S = 5.0
"""After the run, how long the world waits for the orchestrator's stop before leaving."""
STALL_TIMEOUT_S = 10.0
"""A lockstep step that waits this long for commands ends the run with an error naming who."""


WORLD_KERNEL_SOURCES = tuple(Path(m.__file__) for m in (compiled, sensing, kinematics,
                                                        rules_control_point))
"""The sources of the world's compiled kernels (a change recompiles them)."""


def world_kernels_cached() -> bool:
    """Whether the world's kernels are compiled already (else its first run takes ~30 s)."""
    return compiled.compiling_notice(WORLD_KERNEL_SOURCES).mark.exists()


STEP_COLLECTED = object()
"""Put in the inbox by the delivery that completes a lockstep step (`World.take_delivered`)."""


class RunAborted(Exception):
    """The run cannot go on (a robot died, a stop was requested, a stall)."""


@dataclass
class Recorder:
    """The trajectory arrays of `fleet sim`, filled row by row: `cmd` is what each robot
    commanded, `cmd_applied` what the world integrated (delivered, loss policy, saturated)."""

    steps: int
    n: int
    pose: np.ndarray = field(init=False)
    alpha: np.ndarray = field(init=False)
    alpha_v: np.ndarray = field(init=False)
    alpha_dot: np.ndarray = field(init=False)
    cmd: np.ndarray = field(init=False)
    cmd_applied: np.ndarray = field(init=False)
    h: np.ndarray = field(init=False)
    clearance: np.ndarray = field(init=False)
    reference: np.ndarray = field(init=False)
    exact_rounds: np.ndarray = field(init=False)
    live: np.ndarray = field(init=False)
    rows: int = 0

    def __post_init__(self) -> None:
        t, n = self.steps, self.n
        self.pose = np.zeros((t, n, 3))
        self.alpha = np.zeros((t, n, 2))
        self.alpha_v = np.zeros((t, n, 2))
        self.alpha_dot = np.zeros((t, n, 2))
        self.cmd = np.zeros((t, n, 2))
        self.cmd_applied = np.zeros((t, n, 2))
        self.h = np.zeros((t, n))
        self.clearance = np.zeros((t, n))
        self.reference = np.zeros((t, 2))
        self.exact_rounds = np.ones(t, dtype=np.int64)
        self.live = np.ones((t, n), dtype=bool)

    def arrays(self, s: Scenario) -> dict[str, np.ndarray]:
        """The rows recorded so far, in the schema of `protocol.rules.trajectory`."""
        r = self.rows
        rows = {key: getattr(self, key)[:r] for key in ("pose", "alpha", "alpha_v", "alpha_dot",
                                                         "cmd", "cmd_applied", "h", "clearance",
                                                         "reference", "exact_rounds", "live")}
        return trajectory_arrays(np.arange(r) * s.dt, s.robot_ids, rows)


class World:
    def __init__(self, s: Scenario, run: str, transport: Transport, clock: Clock,
                 stage: ReceiveShim, frames: bool = False) -> None:
        """`clock`: lockstep or realtime (`world.clock`); `stage`: the receiving stage the
        commands pass through (faults act there)."""
        self.s = s
        self.run = run
        self.t = transport
        self.clock = clock
        self.ids = s.robot_ids
        self.n = len(self.ids)
        self.index = {rid: i for i, rid in enumerate(self.ids)}
        self.command_senders = {keys.command(run, rid): rid for rid in self.ids}
        """Each robot's command key and its id (a key not here is no robot of the run's)."""
        self.leader = self.index[s.leader]
        self.follower = np.array([rid != s.leader for rid in self.ids])
        self.z = np.array([r.z for r in s.robots], dtype=float)
        self.field = sensing.ObstacleField.from_scenario(s)
        self.field_arrays = self.field.arrays()
        self.rng = np.random.default_rng(s.sensing.seed)
        self.limits = (s.limits.v_max or math.inf, s.limits.omega_max or math.inf)
        self.pose = np.array([r.pose for r in s.robots], dtype=float)
        self.rec = Recorder(s.steps, self.n)
        self.members = Membership(LossPolicy.from_scenario(s))
        self.events: list[dict[str, Any]] = []
        self.current_step = 0
        # the receiving stage: under network faults (lockstep) the world applies the newest
        # command each link has delivered, holding it until a newer one arrives
        self.stage = stage
        self.faulty = bool(stage)   # without faults the stage passes every command as it is
        self.cmd_links = [Link("cmd", rid, keys.WORLD) for rid in self.ids]
        self.stage.count("commands_not_fresh", 0)
        self.stage.count("corrupted", 0)
        self.alive: set[str] = set()
        self.hold_at: int | None = None
        """Lockstep: the orchestrator holds the run before this step (until its release)."""
        self.hold_now = False
        """Lockstep: the orchestrator holds the run before the next step (a SIGUSR1)."""
        self.journal: JournalWriter | None = None
        """The steps done so far, appended in chunks to a file (`protocol.journal`)."""
        self.control_seq = 0            # the last control message taken (each once, in order)
        self.ready: set[str] = set()
        self.admission = Admission(s.steps, s.controller.exact_max_rounds
                                   if s.controller.neighbour_velocity == "exact" else 1)
        self.started = False
        self.finished = False
        self.start_wall = transport.now()
        self.stop_requested = False
        self.missed_commands = 0
        self.missed_at: list[tuple[int, str]] = []
        self.response_s: list[float] = []
        self.sensed_at: float | None = None
        self.late_ticks = 0
        self.command_ages: list[float] = []
        self.timing: dict[str, float] = {"sense_s": 0.0, "wait_commands_s": 0.0}
        self.wall_s = 0.0
        self.loop_cpu_s = 0.0           # the CPU time the steps took, every thread
        block = clock.blocking
        self.sense_pub = {rid: transport.publisher(keys.sense(run, rid), block) for rid in self.ids}
        self.round_pub = transport.publisher(keys.world_round(run), block)
        # frames for a dashboard; it must never hold the run back, so they are dropped if the
        # link is congested
        self.frame_pub = transport.publisher(keys.frame(run), block=False) if frames else None
        self.latest_links: list[Command | None] = [None] * self.n
        self.command_times: list[deque[float]] = [deque() for _ in range(self.n)]
        self.edge_slots = [(self.index[e.a], self.index[e.b],
                            [nid for nid, _ in s.neighbours(e.a)].index(e.b),
                            [nid for nid, _ in s.neighbours(e.b)].index(e.a)) for e in s.edges]
        self.progress_pub = transport.publisher(keys.progress(run), block)
        # one message, at the end: never dropped, whichever the clock
        self.stats_pub = transport.publisher(keys.stats(run, keys.WORLD), True)
        if transport.exact_keys:
            # the routers of a secure run allow only exact keys: one subscription per robot
            # (each delivers into the one inbox, so samples are still taken in arrival order)
            for rid in self.ids:
                transport.subscribe(keys.command(run, rid), "cmd")
        else:
            transport.subscribe(keys.all_commands(run), "cmd",
                                [keys.command(run, rid) for rid in self.ids])
        transport.subscribe(keys.control(run), "control")
        if transport.exact_keys:
            for who in (keys.ORCHESTRATOR, keys.DASHBOARD, *self.ids):
                transport.watch_liveliness(keys.alive(run, who))
            for rid in self.ids:
                transport.watch_liveliness(keys.ready(run, rid))
        else:
            transport.watch_liveliness(keys.all_alive(run))
            transport.watch_liveliness(keys.all_ready(run))
        # the step being collected where Zenoh delivers (`collect`)
        self.wanted: tuple[int, int] | None = None
        self.pending: set[int] = set()
        self.last_command = 0.0
        self.failure: BaseException | None = None
        self._warm_up()
        transport.declare_token(keys.alive(run, keys.WORLD))
        self._last_progress = 0.0

    def _warm_up(self) -> None:
        """Load the compiled kernels now, not on the first tick of a realtime run (compile
        them on the first run of an install: `fleet run` says so beforehand)."""
        with compiled.compiling_notice(WORLD_KERNEL_SOURCES):
            self._call_kernels()

    def _call_kernels(self) -> None:
        n = self.n
        compiled.sense_all(self.pose, self.s.control_point_distance,
                           self.s.robot_security_distance, *self.field_arrays, np.empty((n, 2)),
                           np.empty((n, 2)), np.empty(n, dtype=bool), np.empty(n),
                           np.empty(n, dtype=bool), np.empty(n))
        compiled.move_all(self.pose.copy(), np.zeros((n, 2)), *self.limits, self.s.dt,
                          np.empty((n, 2)))

    # --- messages -----------------------------------------------------------------------------

    def handle(self, item: Sample | LivelinessChange | None) -> list[Command]:
        """Bookkeeping for one inbox item; returns the commands that arrived (this one, if it
        was one the receiving stage lets through now, and those its delay line releases)."""
        arrived: list[Command] = []
        if item is STEP_COLLECTED:       # left by a step that ended as it was given up on
            return arrived
        if isinstance(item, LivelinessChange):
            self.on_liveliness(item)
        elif item is not None and item.tag == "control":
            self.receive_control(item)
        elif item is not None:
            command = self.receive_command(item)
            if command is not None:
                arrived.append(command)
        if self.faulty:                  # without faults nothing is held in a delay line
            arrived.extend(msg for msg, _ in self.stage.due())
        return arrived

    def on_liveliness(self, item: LivelinessChange) -> None:
        who = keys.last_chunk(item.key)
        running = self.started and not self.finished and who in self.index
        if "/ready/" in item.key:
            (self.ready.add if item.alive else self.ready.discard)(who)
            if item.alive and self.clock.rejoins_on_ready and running and \
                    self.members.is_lost(self.index[who]):
                self.rejoin(self.index[who])     # realtime: back from the next tick on
            return
        if item.alive:
            self.alive.add(who)
            return
        self.alive.discard(who)
        if who == keys.ORCHESTRATOR:
            raise RunAborted("the orchestrator disappeared")
        if running and not self.members.is_lost(self.index[who]):
            if self.s.on_robot_loss.action == "abort":
                raise RunAborted(f"{who} disappeared (its liveliness token was dropped)")
            self.lose(self.index[who])

    def receive_control(self, item: Sample) -> None:
        msg = self.t.decode(item, Control, keys.ORCHESTRATOR)
        if not isinstance(msg, Control):
            return
        reason = control_verdict(msg.command, sender_present=keys.ORCHESTRATOR in self.alive,
                                 started=self.started, seq=msg.seq, last_seq=self.control_seq)
        if reason is not None:
            self.t.reject(item.key, reason)
            return
        self.control_seq = msg.seq
        if msg.command == "start":
            self.started = True
            self.start_wall = msg.sent
        elif msg.command == "hold" and msg.step < 0:
            self.hold_now = True
        elif msg.command == "hold":
            self.hold_at = msg.step
        elif msg.command == "release":         # a hold still planned is dropped too
            self.hold_at, self.hold_now = None, False
        else:
            self.stop_requested = True
            if self.started:
                raise RunAborted("stop requested")

    def receive_command(self, item: Sample) -> Command | None:
        """A command decoded, admitted and through the receiving stage, if it arrived now."""
        robot = self.command_senders.get(item.key)
        if robot is None:
            self.t.count_received(item.key)
            self.t.reject(item.key, "unknown_robot")
            return None
        msg = self.t.decode(item, Command, robot)
        if not isinstance(msg, Command):
            return None
        # nothing honest is ahead of the step whose sensing went out, and a robot sends
        # each (step, round) once, in order: one forged command cannot pin a robot
        reason = self.admission.admit(item.key, msg.step, msg.round, self.current_step)
        if reason is not None:
            self.t.reject(item.key, reason)
            return None
        arrived = True
        if self.faulty:                  # without faults the stage passes it as it is
            # Corruption: the content is lost (the tracker never delivers it, like a drop). In
            # lockstep the arrival still counts for the step's barrier, and the recording (an
            # observer, like the in-process engine's) still shows what the robot commanded.
            verdict = self.stage.receive(
                msg, item.payload, self.cmd_links[self.index[robot]],
                lambda raw: self.t.verdict(raw, Command, robot, item.key))
            if verdict.rejected is not None:
                self.t.reject(item.key, verdict.rejected)
            if verdict.content_lost and not verdict.arrived:
                return None
            arrived = verdict.arrived
        self.command_ages.append(item.received - msg.sent)
        if self.frame_pub is not None:
            self.command_times[self.index[robot]].append(time.monotonic())
        return msg if arrived else None

    def lose(self, i: int) -> None:
        """Go on without robot i: its body stays (an obstacle for the others), the world applies
        the loss policy to it, and its neighbours leave it out (it is in the sensings' `lost`)."""
        k = self.current_step
        self.members.lose(i, k, self.delivered_command(k - 1, i) if k > 0 else STOP)
        event = {"step": self.current_step, "t": self.current_step * self.s.dt,
                 "event": "robot_lost", "robot": self.ids[i]}
        self.events.append(event)
        print(f"world: {self.ids[i]} lost at step {self.current_step}", flush=True)
        components = live_components(self.s, {self.ids[j] for j in self.members.since})
        if len(components) > 1:
            self.events.append({"step": self.current_step, "event": "graph_disconnected",
                                "components": components})
            print(f"world: the communication graph is disconnected: "
                  f"{'; '.join('{' + ', '.join(c) + '}' for c in components)}", flush=True)

    def nemesis(self, k: int) -> None:
        """Lockstep process faults due at step k: ask the orchestrator to carry them out and
        wait until the robot is gone, so the fault lands exactly at this step."""
        for event in self.s.process_events:
            i = self.index[event.robot]
            leaving = is_leaving(event.action)
            if step_of(event.at, self.s.dt) != k or leaving == self.members.is_lost(i):
                continue
            self._ask_nemesis(k, event)
            deadline = time.monotonic() + STALL_TIMEOUT_S
            while not self._nemesis_done(event.action, i):
                if time.monotonic() > deadline:
                    hint = (" (a frozen robot is noticed when its Zenoh lease runs out: is "
                            "the lease of --zenoh-config longer than that?)"
                            if event.action == "freeze" else "")
                    raise RunAborted(f"step {k}: {event.action} {event.robot} was asked for "
                                     f"but did not happen in {STALL_TIMEOUT_S:.0f} s{hint}")
                self.handle(self.t.poll(0.05))
            if not leaving:
                self.rejoin(i)
        if self.stage:             # a lost robot sends nothing: no command of it to deliver
            for i in self.members.since:
                self.stage.mark_unsent(self.cmd_links[i], k)

    def rejoin(self, i: int) -> None:
        self.members.rejoin(i)
        k = self.current_step
        self.events.append({"step": k, "t": k * self.s.dt, "event": "robot_rejoined",
                            "robot": self.ids[i]})
        print(f"world: {self.ids[i]} rejoined at step {k}", flush=True)

    def nemesis_realtime(self, k: int) -> None:
        """Realtime process faults due at tick k: ask the orchestrator and go on (the clock
        does not wait). The world notices a loss through liveliness (at once for a kill, when
        the lease runs out for a freeze) and lets a robot back when its ready token comes."""
        for event in self.s.process_events:
            if step_of(event.at, self.s.dt) == k:
                self._ask_nemesis(k, event)

    def _ask_nemesis(self, k: int, event: ProcessEvent) -> None:
        """A typed request on the nemesis key, naming the event by its index in the scenario
        (the orchestrator carries out only a scheduled event, once). The publisher is declared
        at the first request: a run without process events never declares it."""
        if getattr(self, "nemesis_pub", None) is None:
            self.nemesis_pub = self.t.publisher(keys.nemesis(self.run), self.clock.blocking)
        index = next(i for i, e in enumerate(self.s.process_events) if e is event)
        self.nemesis_pub.put(NemesisOp(keys.WORLD, self.nemesis_pub.next_seq(), self.t.now(), k,
                                       index, event.action, event.robot))

    def _nemesis_done(self, action: str, i: int) -> bool:
        """A killed robot is gone when its token is; a frozen one when its lease has run out
        (the fleet's way of noticing); a restarted or thawed one is back with its ready token
        on a new session."""
        if is_leaving(action):
            return self.members.is_lost(i)
        return self.ids[i] in self.ready and self.ids[i] in self.alive

    def wait_for_stop(self, timeout: float) -> None:
        """Stay until the orchestrator says stop (or goes away), so the robots hear the stop
        before they see the world leave, and end cleanly."""
        self.finished = True
        deadline = time.monotonic() + timeout
        while not self.stop_requested and time.monotonic() < deadline and \
                keys.ORCHESTRATOR in self.alive:       # nobody left to send the stop
            try:
                self.handle(self.t.poll(0.05))
            except RunAborted:
                return

    def wait_until_started(self, timeout: float) -> None:
        began = time.monotonic()
        deadline = began + timeout
        ready_declared = False
        while not self.started:
            if self.stop_requested:
                raise RunAborted("stop requested before the start")
            if not ready_declared and time.monotonic() > deadline:    # ready: held is fine
                missing = sorted(set(self.ids) - self.alive)
                raise RunAborted(f"not started after {timeout:.0f} s (not connected: "
                                 f"{', '.join(missing) or 'none'})")
            if keys.ORCHESTRATOR not in self.alive and \
                    time.monotonic() - began > ORCHESTRATOR_GRACE_S:
                raise RunAborted(f"the orchestrator is not there (not seen in "
                                 f"{ORCHESTRATOR_GRACE_S:.0f} s)")
            if not ready_declared and {keys.ORCHESTRATOR, *self.ids} <= self.alive:
                self.t.declare_token(keys.ready(self.run, keys.WORLD))
                ready_declared = True
            self.handle(self.t.poll(0.05))

    def wait_until(self, due: float) -> None:
        """Lockstep, paced: until the monotonic time `due`, taking what comes meanwhile."""
        while (left := due - time.monotonic()) > 0:
            self.handle(self.t.poll(min(left, 0.05)))

    def held(self, k: int) -> bool:
        return self.hold_now or (self.hold_at is not None and k >= self.hold_at)

    def wait_while_held(self, k: int) -> None:
        """Lockstep: before step k, while the orchestrator holds the run there (every robot
        waits for its sensing meanwhile, as long as it takes); says so in its progress."""
        if not self.held(k):
            return
        if self.journal is not None:      # the journal holds every step done while held
            self.journal.append(self.rec)
        self.publish_progress(k, detail="held", force=True)
        print(f"world: held before step {k}", flush=True)
        while self.held(k):
            self.handle(self.t.poll(0.05))
        self.publish_progress(k, detail="released", force=True)
        print(f"world: released at step {k}", flush=True)

    def publish_progress(self, step: int, status: str = "running", detail: str = "",
                         force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_progress > 0.25:
            self._last_progress = now
            self.progress_pub.put(Progress(keys.WORLD, self.progress_pub.next_seq(), self.t.now(),
                                           step, self.s.steps, status, detail))

    # --- one step -----------------------------------------------------------------------------

    def sense(self, k: int) -> None:
        """Control points, ground-truth clearance and every robot's sensing at step k."""
        n = self.n
        alpha = self.rec.alpha[k]
        offset = np.empty((n, 2))
        inside = np.empty(n, dtype=bool)
        sigma = np.empty(n)
        valid = np.empty(n, dtype=bool)
        compiled.sense_all(self.pose, self.s.control_point_distance,
                           self.s.robot_security_distance, *self.field_arrays, alpha, offset,
                           inside, sigma, valid, self.rec.clearance[k])
        if self.s.sensing.mode == "range_finder":
            se = self.s.sensing
            scan = sensing.range_scan(self.field, alpha.copy(), self.pose[:, 2], self.pose[:, :2],
                                      self.s.robot_radius, self.s.robot_security_distance,
                                      se.beams, se.max_range, se.noise_std, self.rng,
                                      compiled.beam_hits)
            offset, inside, sigma, valid = scan.offset_robot, scan.inside, scan.sigma, scan.valid
        self.rec.pose[k] = self.pose
        self.rec.alpha_v[k] = alpha - self.z
        now = self.t.now()
        lost = self.members.since
        out = self.lost_ids()
        for i in lost:
            self.rec.live[k, i] = False
        t = k * self.s.dt
        # as Python floats and bools once (the same values), not one numpy scalar at a time
        rows = zip(self.ids, self.pose.tolist(), offset.tolist(), inside.tolist(),
                   sigma.tolist(), valid.tolist())
        for i, (rid, (x, y, theta), (ox, oy), inside_i, sigma_i, valid_i) in enumerate(rows):
            if i in lost:
                continue
            pub = self.sense_pub[rid]
            pub.put(Sense(keys.WORLD, pub.next_seq(), now, k, t, (x, y, theta), (ox, oy),
                          inside_i, sigma_i, valid_i, out))

    def lost_ids(self) -> list[str]:
        """The robots counted out of the current step, in the scenario's order (what a sensing
        and a frame name as `lost`)."""
        return [self.ids[i] for i in sorted(self.members.since)]

    def publish_frame(self, k: int) -> None:
        if self.frame_pub is None:
            return
        ages, stale = [], []
        for a, b, slot_ab, slot_ba in self.edge_slots:   # the worse of both directions
            ca, cb = self.latest_links[a], self.latest_links[b]
            ages.append(max(_link(ca, "link_age_ms", slot_ab), _link(cb, "link_age_ms", slot_ba)))
            stale.append(max(_link(ca, "link_stale", slot_ab), _link(cb, "link_stale", slot_ba)))
        r = self.rec
        now = time.monotonic()
        rates = []
        for arrivals in self.command_times:
            while arrivals and arrivals[0] < now - 1.0:
                arrivals.popleft()
            rates.append(float(len(arrivals)))
        self.frame_pub.put(Frame(keys.WORLD, self.frame_pub.next_seq(), self.t.now(), k,
                                 k * self.s.dt, r.pose[k].ravel().tolist(),
                                 r.alpha_v[k].ravel().tolist(), r.cmd[k].ravel().tolist(),
                                 r.h[k].tolist(), r.clearance[k].tolist(),
                                 (float(r.reference[k, 0]), float(r.reference[k, 1])),
                                 ages, stale, rates, self.lost_ids()))

    def record_command(self, k: int, i: int, c: Command) -> None:
        self.latest_links[i] = c
        rec = self.rec
        # one element at a time: a row from a tuple costs twice as much in numpy
        cmd, alpha_dot = rec.cmd[k, i], rec.alpha_dot[k, i]
        cmd[0], cmd[1] = c.v, c.omega
        alpha_dot[0], alpha_dot[1] = c.alpha_dot
        rec.h[k, i] = c.h
        if i == self.leader:
            rec.reference[k] = c.reference

    def applied_command(self, k: int, i: int) -> tuple[float, float]:
        if self.members.is_lost(i):       # the loss policy (`protocol.rules.membership`)
            return self.members.lost_command(i, k)
        return self.delivered_command(k, i)

    def delivered_command(self, k: int, i: int) -> tuple[float, float]:
        """The newest command of robot i the link has delivered by step k."""
        if not self.stage:
            return self.rec.cmd[k, i, 0], self.rec.cmd[k, i, 1]
        held = self.stage.held(self.cmd_links[i], k)
        self.stage.count("commands_not_fresh", held != k)
        if held is None:
            return 0.0, 0.0
        return self.rec.cmd[held, i, 0], self.rec.cmd[held, i, 1]

    def integrate(self, k: int) -> None:
        """Apply and record each robot's command of step k (delivered or the loss policy's,
        saturated) and move its body over dt."""
        if self.faulty or self.members.since:
            commands = np.array([self.applied_command(k, i) for i in range(self.n)])
        else:                           # every command as delivered at this step
            commands = self.rec.cmd[k]
        compiled.move_all(self.pose, commands, *self.limits, self.s.dt, self.rec.cmd_applied[k])

    def collect(self, k: int, round_: int) -> None:
        """Lockstep: wait for every live robot's command for (k, round_). On the lockstep
        world's `direct` session each command is taken (decoded, admitted, recorded) in the
        thread Zenoh delivers it in, and this thread is woken once, by the one that completes
        the step, instead of once per command. (The next step's sensings are not sent from
        there: on Zenoh's one-thread runtime a put that waits for room in a link's queue, as
        the sensings of a secure run on the one link to the router do, would wait for the
        thread it holds.) It takes the liveliness changes meanwhile (a robot lost mid-step
        shrinks what the step waits for) and aborts a step that has stalled."""
        self.pending = set(range(self.n)) - set(self.members.since)
        if not self.pending:
            return
        self.wanted = (k, round_)
        self.last_command = time.monotonic()
        self.failure = None
        self.t.deliver_to(self.take_delivered)     # what the inbox holds first, in order
        try:
            while True:
                item = self.t.poll(0.5)
                if item is STEP_COLLECTED:
                    break
                self.t.run_locked(lambda: self.take_delivered(item))
                if self.wanted is not None and \
                        time.monotonic() - self.last_command > STALL_TIMEOUT_S:
                    missing = ", ".join(self.ids[i] for i in sorted(self.pending))
                    raise RunAborted(f"step {k} round {round_}: no command from {missing} "
                                     f"for {STALL_TIMEOUT_S:.0f} s")
        finally:
            self.wanted = None
            self.t.deliver_to(None)
        if self.failure is not None:
            raise self.failure

    def take_delivered(self, item: Sample | LivelinessChange | None) -> None:
        """One item for the step being collected (`collect`), under the
        transport's lock. Once the step is complete, items go back to the inbox for this
        process's loop, as they would come without the handler. Never raises: what ends the
        run is handed to the collecting thread."""
        if self.wanted is None:
            if item is not None:
                self.t.inbox.put(item)
            return
        k, round_ = self.wanted
        try:
            for msg in self.handle(item):
                i = self.index[msg.sender]
                if msg.step == k and msg.round == round_ and i in self.pending:
                    self.record_command(k, i, msg)
                    self.pending.discard(i)
                    self.last_command = time.monotonic()
                else:
                    self.t.reject(keys.command(self.run, msg.sender), "stale")
            since = self.members.since      # every robot still waited for is lost? (no copy)
            done = not self.pending or (bool(since) and self.pending <= since.keys())
        except BaseException as why:  # noqa: B902 (raised in the collecting thread)
            self.failure, done = why, True
        if done:
            self.wanted = None
            self.t.inbox.put(STEP_COLLECTED)  # type: ignore[arg-type]

    def receive_until(self, until: float, latest: list[Command | None],
                      wanted_step: int | None = None) -> float:
        """Realtime: keep the latest command of each robot until `until` (monotonic), or until
        every robot's command for `wanted_step` is in; then take what is already queued.
        Returns how long past `until` this process woke up (0 if on time)."""
        while (remaining := until - time.monotonic()) > 0:
            if wanted_step is not None and all(c is not None and c.step >= wanted_step
                                               for c in latest):
                break
            due = self.stage.next_due()
            wait = remaining if due is None else max(0.0, min(remaining, due - time.monotonic()))
            self._keep_latest(self.handle(self.t.poll(wait)), latest)
        overslept = max(0.0, time.monotonic() - until)
        while not self.t.inbox.empty():
            self._keep_latest(self.handle(self.t.poll(0)), latest)
        self._keep_latest(self.handle(None), latest)
        return overslept

    def _keep_latest(self, arrived: list[Command], latest: list[Command | None]) -> None:
        for c in arrived:
            i = self.index[c.sender]
            if latest[i] is None or c.step >= latest[i].step:  # type: ignore[union-attr]
                latest[i] = c
            # how long after the sensing of its step each command arrived
            if c.step == self.rec.rows and self.sensed_at is not None:
                self.response_s.append(time.monotonic() - self.sensed_at)

    def take_latest(self, k: int, latest: list[Command | None]) -> None:
        """Realtime: record step k with each robot's latest command; a command that is not
        from step k is a missed period of that robot."""
        for i, c in enumerate(latest):
            if self.members.is_lost(i):     # the loss policy drives its body; nothing missed
                continue
            if c is None or c.step != k:
                self.missed_commands += 1
                if len(self.missed_at) < 1000:
                    self.missed_at.append((k, self.ids[i]))
            if c is not None:
                self.record_command(k, i, c)

    def loop(self) -> None:
        """process faults -> sensing out -> collect the commands -> integrate -> frame, for
        every step; the clock says how commands are collected and process faults land."""
        started = time.perf_counter()
        cpu_from = cpu_s()
        try:
            self.clock.begin(self)
            for k in range(self.s.steps):
                self.current_step = k
                self.clock.process_faults(self, k)
                t0 = time.perf_counter()
                self.sense(k)
                self.sensed_at = time.monotonic()
                self.timing["sense_s"] += time.perf_counter() - t0
                self.clock.collect(self, k)
                self.integrate(k)
                self.rec.rows = k + 1
                if self.journal is not None:
                    self.journal.maybe_append(self.rec)
                self.publish_frame(k)
                self.publish_progress(k + 1)
        finally:
            self.loop_cpu_s = cpu_s() - cpu_from
        self.wall_s = time.perf_counter() - started

    def stats(self) -> dict[str, Any]:
        ages = np.array(self.command_ages) if self.command_ages else np.zeros(1)
        return {**process_usage(), "process": keys.WORLD, "steps": self.rec.rows,
                "wall_s": self.wall_s,
                "loop_cpu_s": self.loop_cpu_s,
                "realtime": self.clock.realtime, "missed_commands": self.missed_commands,
                "missed_at": self.missed_at,
                "response_ms": _percentiles_ms(self.response_s),
                "late_ticks": self.late_ticks, "timing": self.timing,
                "commands_held_by_faults": self.stage.counts["commands_not_fresh"],
                "commands_corrupted": self.stage.counts["corrupted"], "events": self.events,
                "faults_on_received": self.stage.stats(),
                "command_age_ms": {"p50": float(np.percentile(ages, 50) * 1e3),
                                   "p99": float(np.percentile(ages, 99) * 1e3)},
                **self.t.counters()}


def live_components(s: Scenario, lost: set[str]) -> list[list[str]]:
    """Connected components of the communication graph without the lost robots."""
    return graph_components([r for r in s.robot_ids if r not in lost], s.edges)


def _link(c: Command | None, name: str, slot: int) -> float:
    """A robot's report on its link to a neighbour slot (0 before its first command)."""
    values = getattr(c, name) if c is not None else []
    return values[slot] if slot < len(values) else 0.0


def _percentiles_ms(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    arr = np.array(values) * 1e3
    return {f"p{q}": float(np.percentile(arr, q)) for q in (50, 90, 99, 100)}


def main_world(s: Scenario, run: str, transport: Transport, out: Path, realtime: bool,
               start_timeout: float, frames: bool = False, pace: float = 0.0) -> int:
    """Run the world; whatever ends the run (its end, an error, a stop, SIGTERM/SIGINT, a bug)
    the trajectory of the steps done is saved. A trajectory that cannot be written is the
    world's error, reported to the orchestrator by path and reason."""
    clock: Clock = RealtimeClock(s.dt, len(s.robots)) if realtime else LockstepClock(
        s.dt / pace if pace > 0 else 0.0)
    stage = ReceiveShim(FaultSchedule.from_scenario(s), realtime)
    world = World(s, run, transport, clock, stage, frames)
    world.journal = JournalWriter(out, list(s.robot_ids), s.dt)
    status, detail, code = "done", "", 0
    raised: BaseException | None = None
    try:
        world.wait_until_started(start_timeout)
        print(f"world: started ({'realtime' if realtime else 'lockstep'}, {s.steps} steps)",
              flush=True)
        world.loop()
    except RunAborted as err:
        status, detail, code = "error", str(err), 1
    except KeyboardInterrupt as err:
        status, detail, code, raised = "error", f"interrupted ({err or 'signal'})", 130, err
    except Exception as err:        # a bug: save what was done, then let it be reported
        status, detail, code, raised = "error", f"{type(err).__name__}: {err}", 1, err
    try:
        with deferred_interrupts():
            world.journal.append(world.rec)      # the last steps too, should the save fail
            problem = save_trajectory(out, world.rec.arrays(s))
            if problem is not None and world.journal.could_make_room_for(world.rec):
                # the journal holds every step and its space is what the .npz lacks
                world.journal.remove()
                problem = save_trajectory(out, world.rec.arrays(s))
    except KeyboardInterrupt as err:    # it held the signal until the trajectory was saved
        raised = raised or err
        problem, code = None, 130
    if problem is not None:
        status, detail, code = "error", problem, 1
        world.journal.close()           # it holds what could not be saved, if it is there
    else:
        world.journal.remove()
    body = {**world.stats(), "log_write_errors": failed_log_writes()}
    try:
        (out / "stats").mkdir(exist_ok=True)
        write_json(out / "stats" / "world.json", body)
    except OSError:
        pass                        # the orchestrator gets them on the wire too
    world.publish_progress(world.rec.rows, status, detail, force=True)
    world.stats_pub.put(Stats(keys.WORLD, world.stats_pub.next_seq(), world.t.now(),
                              json.dumps(body)))
    print(f"world: {status} after {world.rec.rows} steps {detail}".rstrip(), flush=True)
    if raised is not None:
        raise raised
    world.wait_for_stop(STOP_WAIT_S)
    return code


def save_trajectory(out: Path, arrays: dict[str, np.ndarray]) -> str | None:
    """`trajectory.npz`, whole or not at all; None, or what kept it from being written."""
    path = out / "trajectory.npz"
    try:
        out.mkdir(parents=True, exist_ok=True)
        write_npz(path, arrays)
    except OSError as err:
        return f"could not write {path}: {err.strerror or err}"
    return None
