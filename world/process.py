"""The world process: ground truth, sensing, integration, recording.

It owns the robots' true poses. Each step it publishes every robot's sensing (its pose, as
odometry or motion capture would give it, and its nearest obstacle, other robots included),
collects their commands, saturates and integrates them, and records the trajectory. It writes
`trajectory.npz` in the `fleet sim` format when the run ends, and a journal of the steps done
meanwhile (`protocol.journal`) for a world that dies.

One loop for both clocks (`World.loop`): process faults -> measure -> sensing out -> collect
the commands -> apply -> sinks; the clock (`world.clock`, lockstep or realtime) collects the
commands and lands the process faults, on the world's parts (`WorldPort`); the bodies
(`world.bodies`) measure and move; the sinks (`world.sinks`: journal, dashboard frames, ROS 2
live view, progress) take each step once it is done. The model's step is shared with every
engine: `model.compiled.sense_all` and `move_all`. Commands pass through the receiving stage
(`faults.receiving_stage`), which returns a verdict on each.

Process faults: the world asks the orchestrator's nemesis for each planned event (in lockstep it
waits at that step until it has happened), keeps a lost robot's body under the loss policy
(`protocol.rules.membership`), names it in every sensing's `lost` list, reports a disconnected
graph and lets a restarted robot back on its ready token, a thawed one on the token of its new
session (`keys.rejoined`).
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from faults.base import Link
from faults.receiving_stage import ReceivingStage
from protocol.atomic_files import write_json, write_npz
from protocol.journal import JournalWriter
from protocol.rules import control_point as rules_control_point
from protocol.rules.commands import delivered
from protocol.rules.sizes import fault_schedule
from protocol.rules.membership import is_leaving, unsent_links
from protocol.scenario.sections.ros2 import ros2_of
from protocol.scenario.spec import Scenario
from protocol.session.access_rules import rejoin_tokens
from protocol.session.transport import Transport
from protocol.shell import (ORCHESTRATOR_GRACE_S, cpu_s, deferred_interrupts, failed_log_writes,
                            percentiles_ms, process_usage)
from protocol.wire import keys
from protocol.wire.messages import Command, Round, Sense, Stats
from model import compiled, kinematics, sensing
from model.arrays import ScenarioArrays
from model.bodies import Measured
from model.trajectory import Trajectory
from world.bodies import Bodies, SimulatedBodies
from world.clock import LockstepWorldClock, RealtimeWorldClock, RunAborted
from world.inbox import WorldInbox
from world.process_faults import ProcessFaults
from world.sinks import FrameSink, JournalSink, ProgressSink, Sink, StepDone
from world.step_phases import StepPhases
from world.tick_phase import TickPhase
from world.reports import Reports, age_percentiles_ms

Clock = LockstepWorldClock | RealtimeWorldClock

STOP_WAIT_S = 5.0
"""After the run, how long the world waits for the orchestrator's stop before leaving."""


WORLD_KERNEL_SOURCES = tuple(Path(m.__file__) for m in (compiled, sensing, kinematics,
                                                        rules_control_point))
"""The sources of the world's compiled kernels (a change recompiles them)."""


def world_kernels_cached() -> bool:
    """Whether the world's kernels are compiled already (else its first run takes ~30 s)."""
    return compiled.compiling_notice(WORLD_KERNEL_SOURCES).mark.exists()


class World:
    """The world process's state and its step; the clock's `WorldPort`."""

    def __init__(self, s: Scenario, run: str, transport: Transport, clock: Clock,
                 stage: ReceivingStage, frames: bool = False,
                 bodies: Bodies | None = None, journal: JournalWriter | None = None,
                 live_view: Any = None) -> None:
        """`clock`: lockstep or realtime (`world.clock`); `stage`: the receiving stage the
        commands pass through (faults act there); `bodies`: who moves the robots
        (`world.bodies`: the world's own unicycles unless told otherwise); `journal`: where
        the steps done are kept for a world that dies; `live_view`: the ROS 2 view of
        `--ros2-publish`. With `frames` a dashboard gets a frame a step."""
        self.scenario = s
        self.run = run
        self.transport = transport
        self.clock = clock
        self.arrays = ScenarioArrays.of(s)
        """The scenario's robots, offsets, limits and obstacles (`model.arrays`)."""
        self.ids, self.index = self.arrays.ids, self.arrays.index      # what the clocks read
        self.field_arrays = self.arrays.field.arrays()
        self.rng = np.random.default_rng(s.sensing.seed)
        self.pose = self.arrays.start_pose.copy()
        self.trajectory = Trajectory.empty(self.arrays, s.steps)
        self.bodies: Bodies = bodies if bodies is not None else SimulatedBodies()
        self.measured = Measured()      # of the current step: no sensing to a body without pose
        self.faults = ProcessFaults(s, run, transport, clock.blocking)
        self.members = self.faults.members
        self.current_step = 0
        # the receiving stage: under network faults (lockstep) the world applies the newest
        # command each link has delivered, holding it until a newer one arrives
        self.stage = stage
        self.faulty = bool(stage)   # without faults the stage passes every command as it is
        self.silenced: set[int] = set()     # lost as their bodies went silent: `rejoin_heard`
        self.cmd_links = [Link("cmd", rid, keys.WORLD) for rid in self.ids]
        self.stage.count("commands_not_fresh", 0)
        self.stage.count("corrupted", 0)
        self.journal = journal
        """The steps done so far, appended in chunks to a file (`protocol.journal`)."""
        self.sensed_at: float | None = None
        self.wall_s = 0.0
        self.loop_cpu_s = 0.0           # the CPU time the steps took, every thread
        self.phases = StepPhases()
        self._declare(frames)
        self.sinks: list[Sink] = [
            *([JournalSink(journal)] if journal is not None else []),
            *([FrameSink(self.reports)] if frames else []),
            *([live_view] if live_view is not None else []),
            ProgressSink(self.reports)]
        """What each step feeds once it is done (`world.sinks`), in this order."""
        self.inbox = WorldInbox(s, run, transport, stage, self.faults, clock.rejoins_on_ready,
                                self.lose, self.reports.command_came)
        self.control = self.inbox.control
        self.alive, self.ready = self.inbox.alive, self.inbox.ready
        warm_up(self.arrays, s, self.pose)
        transport.declare_token(keys.alive(run, keys.WORLD))

    def _declare(self, frames: bool) -> None:
        """Publishers, subscriptions and liveliness watches on the world's session."""
        t, run, block = self.transport, self.run, self.clock.blocking
        self.sense_pub = {rid: t.publisher(keys.sense(run, rid), block) for rid in self.ids}
        self.round_pub = t.publisher(keys.world_round(run), block)
        self.reports = Reports(self.scenario, run, t, block, frames)
        # one message, at the end: never dropped, whichever the clock
        self.stats_pub = t.publisher(keys.stats(run, keys.WORLD), True)
        if t.exact_keys:
            # the routers of a secure run allow only exact keys: one subscription per robot
            # (each delivers into the one inbox, so samples are still taken in arrival order)
            for rid in self.ids:
                t.subscribe(keys.command(run, rid), "cmd")
        else:
            t.subscribe(keys.all_commands(run), "cmd", [keys.command(run, rid) for rid in self.ids])
        t.subscribe(keys.control(run), "control")
        if t.exact_keys:
            for who in (keys.ORCHESTRATOR, keys.DASHBOARD, *self.ids):
                t.watch_liveliness(keys.alive(run, who))
            for rid in self.ids:
                t.watch_liveliness(keys.ready(run, rid))
                for key in rejoin_tokens(self.scenario, run, rid):
                    t.watch_liveliness(key)
        else:
            t.watch_liveliness(keys.all_alive(run))
            t.watch_liveliness(keys.all_ready(run))
            if any(e.action == "thaw" for e in self.scenario.process_events):
                t.watch_liveliness(keys.all_rejoined(run))

    # --- what only the world does, for its clock -------------------------------------------

    def command_in(self, k: int, i: int, c: Command) -> None:
        """A robot's command of step k, sent to its body at once when nothing stands between
        its arrival and what the step applies (no network faults: the delivered command is the
        one that came; a live robot: not the loss policy's); `integrate` sends the rest."""
        if not self.faulty and not self.members.is_lost(i):
            row = self.trajectory.cmd[k]        # `record` writes the same command later
            row[i, 0], row[i, 1] = c.v, c.omega
            self.bodies.apply(k, self.pose, row, self.arrays.limits, self.scenario.dt, None,
                              (i,))

    def publish_round(self, k: int, round_: int) -> None:
        self.round_pub.put(Round(keys.WORLD, self.round_pub.next_seq(), self.transport.now(), k,
                                 round_))

    def record(self, k: int, i: int, c: Command) -> None:
        self.reports.latest_links[i] = c
        rec = self.trajectory
        # one element at a time: a row from a tuple costs twice as much in numpy
        cmd, alpha_dot = rec.cmd[k, i], rec.alpha_dot[k, i]
        cmd[0], cmd[1] = c.v, c.omega
        alpha_dot[0], alpha_dot[1] = c.alpha_dot
        rec.h[k, i] = c.h
        if i == self.arrays.leader:
            rec.reference[k] = c.reference

    # --- process faults -----------------------------------------------------------------------

    def land_process_faults(self, k: int, wait: bool) -> None:
        self.faults.land(k, wait, self._nemesis_happened,
                         lambda: self.inbox.take(self.inbox.poll(0.05)))
        if wait and self.stage:    # a lost robot sends nothing: no command of it to deliver
            for link in unsent_links(self.lost_ids(), self.scenario.neighbour_ids, keys.WORLD):
                self.stage.mark_unsent(link, k)

    def _nemesis_happened(self, action: str, i: int) -> bool:
        """A killed robot is gone when its token is; a frozen one when its lease has run out
        (the fleet's way of noticing); a restarted or thawed one is back with its ready token
        on a new session."""
        if is_leaving(action):
            return self.members.is_lost(i)
        who = self.ids[i]
        if action == "thaw" and self.inbox.sessions.get(who, 0) < self.faults.thaws[i]:
            return False    # its ready token may be its old session's, alive for a moment
        return who in self.ready and who in self.alive

    def lose(self, i: int, why: str | None = None) -> None:
        self.silenced.discard(i)        # lost for another reason than its body's silence
        k = self.current_step
        self.faults.lose(i, k, lambda: self.delivered_command(k - 1, i), why)

    # --- holding, the start, the end -----------------------------------------------------------

    def wait_while_held(self, k: int) -> None:
        """Lockstep: before step k, while the orchestrator holds the run there (every robot
        waits for its sensing meanwhile, as long as it takes); says so in its progress."""
        if not self.control.held(k):
            return
        if self.journal is not None:      # the journal holds every step done while held
            self.journal.append(self.trajectory)
        self.reports.progress(k, detail="held", force=True)
        print(f"world: held before step {k}", flush=True)
        while self.control.held(k):
            self.inbox.take(self.inbox.poll(0.05))
        self.reports.progress(k, detail="released", force=True)
        print(f"world: released at step {k}", flush=True)

    # --- one step -----------------------------------------------------------------------------

    def loop(self) -> None:
        """head (process faults -> measure -> sensing out) -> collect the commands -> tail
        (apply -> sinks), for every step; the clock says how commands are collected and
        process faults land."""
        started = time.perf_counter()
        cpu_from = cpu_s()
        try:
            self.clock.begin(self)
            for k in range(self.scenario.steps):
                self.head(k)
                self.clock.collect(self, k)
                self.tail(k)
        finally:
            self.loop_cpu_s = cpu_s() - cpu_from
        self.wall_s = time.perf_counter() - started

    def head(self, k: int) -> None:
        """Step k up to its sensings: the process faults due, the bodies' poses, the sensing
        of every robot out."""
        began = time.perf_counter()
        self.current_step = self.inbox.step = k
        self.clock.process_faults(self, k)
        self.measure(k)
        self.clock.follow(k, self.measured.newest_at)
        self.phases.faults += time.perf_counter() - began
        self.sense(k)        # times its own phases, sense and publish
        self.sensed_at = time.monotonic()

    def tail(self, k: int) -> None:
        """Step k from its commands on: applied, recorded, fed to the sinks."""
        began = time.perf_counter()
        self.integrate(k)
        self.trajectory.rows = k + 1
        applied = time.perf_counter()
        lost = self.lost_ids() if self.members.since else []
        done = StepDone(k, self.pose, self.trajectory, lost)
        for sink in self.sinks:
            sink.step(done)
        self.phases.apply += applied - began
        self.phases.sinks += time.perf_counter() - applied

    def measure(self, k: int) -> None:
        """Step k's poses from the bodies; a body silent too long is a lost robot."""
        self.measured = self.bodies.measure(
            k, self.pose, not self.clock.realtime, lambda i: not self.members.is_lost(i),
            lambda: self.inbox.take(self.inbox.poll(0.5)))
        lose_silent(self, self.measured.silent)
        rejoin_heard(self, k, self.measured.back)

    def sense(self, k: int) -> None:
        """Control points, ground-truth clearance and every robot's sensing at step k."""
        began = time.perf_counter()
        n = self.arrays.n
        alpha = self.trajectory.alpha[k]
        offset = np.empty((n, 2))
        inside = np.empty(n, dtype=bool)
        sigma = np.empty(n)
        valid = np.empty(n, dtype=bool)
        compiled.sense_all(self.pose, self.scenario.control_point_distance,
                           self.scenario.robot_security_distance, self.field_arrays, alpha,
                           (offset, inside, sigma, valid, self.trajectory.clearance[k]))
        if self.scenario.sensing.mode == "range_finder":
            scan = sensing.scenario_scan(self.scenario, self.arrays.field, alpha.copy(), self.pose,
                                         self.rng,
                                         compiled.beam_hits)
            offset, inside, sigma, valid = scan.offset_robot, scan.inside, scan.sigma, scan.valid
        if (own := self.measured.readings) is not None:     # the robots' own scans
            offset, inside, sigma, valid = own
        self.trajectory.pose[k] = self.pose
        self.trajectory.alpha_v[k] = alpha - self.arrays.z
        now = self.transport.now()
        lost = self.members.since
        out = self.lost_ids()
        for i in lost:
            self.trajectory.live[k, i] = False
        t = k * self.scenario.dt
        publishing = time.perf_counter()
        self.phases.sense += publishing - began
        # as Python floats and bools once (the same values), not one numpy scalar at a time
        rows = zip(self.ids, self.pose.tolist(), offset.tolist(), inside.tolist(),
                   sigma.tolist(), valid.tolist())
        no_pose = self.measured.stale
        for i, (rid, (x, y, theta), (ox, oy), inside_i, sigma_i, valid_i) in enumerate(rows):
            if i in lost or i in no_pose:
                continue
            pub = self.sense_pub[rid]
            pub.put(Sense(keys.WORLD, pub.next_seq(), now, k, t, (x, y, theta), (ox, oy),
                          inside_i, sigma_i, valid_i, out))
        self.phases.publish += time.perf_counter() - publishing

    def lost_ids(self) -> list[str]:
        """The robots counted out of the current step, in the scenario's order (what a sensing
        and a frame name as `lost`)."""
        return [self.ids[i] for i in sorted(self.members.since)]

    def applied_command(self, k: int, i: int) -> tuple[float, float]:
        if self.members.is_lost(i):       # the loss policy (`protocol.rules.membership`)
            return self.members.lost_command(i, k)
        return self.delivered_command(k, i)

    def delivered_command(self, k: int, i: int) -> tuple[float, float]:
        """The newest command of robot i the link has delivered by step k."""
        if not self.stage:
            return self.trajectory.cmd[k, i, 0], self.trajectory.cmd[k, i, 1]
        held = self.stage.held(self.cmd_links[i], k)
        self.stage.count("commands_not_fresh", held != k)
        return delivered(-1 if held is None else held, self.trajectory.cmd, i)

    def integrate(self, k: int) -> None:
        """Apply and record each robot's command of step k (delivered or the loss policy's,
        saturated) and move its body over dt."""
        if self.faulty or self.members.since:
            commands = np.array([self.applied_command(k, i) for i in range(self.arrays.n)])
        else:                           # every command as delivered at this step
            commands = self.trajectory.cmd[k]
        self.bodies.apply(k, self.pose, commands, self.arrays.limits, self.scenario.dt,
                          self.trajectory.cmd_applied[k])


def warm_up(arrays: ScenarioArrays, s: Scenario, pose: np.ndarray) -> None:
    """Load the compiled kernels now, not on the first tick of a realtime run (compile them
    on the first run of an install: `fleet run` says so beforehand)."""
    with compiled.compiling_notice(WORLD_KERNEL_SOURCES), compiled.loading_kernels():
        n = arrays.n
        compiled.sense_all(pose, s.control_point_distance, s.robot_security_distance,
                           arrays.field.arrays(), np.empty((n, 2)),
                           (np.empty((n, 2)), np.empty(n, dtype=bool), np.empty(n),
                            np.empty(n, dtype=bool), np.empty(n)))
        compiled.move_all(pose.copy(), np.zeros((n, 2)), *arrays.limits, s.dt,
                          np.empty((n, 2)))


def world_stats(world: World) -> dict[str, Any]:
    """`stats/world.json`: the world's loop, its clock, what the faults did, its bodies."""
    clock = world.clock.stats()
    return {**process_usage(), "process": keys.WORLD, "steps": world.trajectory.rows,
            "wall_s": world.wall_s, "loop_cpu_s": world.loop_cpu_s,
            "realtime": world.clock.realtime, "missed_commands": clock["missed_commands"],
            "missed_at": clock["missed_at"], "response_ms": percentiles_ms(clock["response_s"]),
            "late_ticks": clock["late_ticks"],
            **({"ticks_moved_earlier_ms": clock["ticks_moved_earlier_ms"]}
               if "ticks_moved_earlier_ms" in clock else {}),
            "timing": {"sense_s": world.phases.sense + world.phases.publish,
                       "wait_commands_s": clock["wait_commands_s"],
                       "phases_us_per_step": step_phases(world)},
            "commands_held_by_faults": world.stage.counts["commands_not_fresh"],
            "commands_corrupted": world.stage.counts["corrupted"], "events": world.faults.events,
            "faults_on_received": world.stage.stats(),
            "command_age_ms": age_percentiles_ms(world.inbox.command_ages),
            **({"bodies": bodies} if (bodies := _bodies_stats(world.bodies)) else {}),
            **world.transport.counters()}


def step_phases(world: World) -> dict[str, float]:
    """The step's phases (`world.step_phases`), the decoding of commands taken out of the
    admission's share, which timed it with the rest of taking a command."""
    receive = world.inbox.decode_s
    phases = replace(world.phases, receive=receive, admit=max(0.0, world.phases.admit - receive))
    return phases.report(world.wall_s, world.trajectory.rows)


def _bodies_stats(bodies: Bodies) -> dict[str, Any]:
    """The bodies' own counts for stats.json (none for the world's own)."""
    report = bodies.report()
    if report["name"] == "simulated":
        return {}
    return {key: value for key, value in report.items() if key not in ("name", "unheard")}


def lose_silent(world: World, silent: set[int]) -> None:
    """Robots whose bodies have gone silent: the run aborts or goes on without them, as
    `on_robot_loss` says."""
    for i in sorted(silent):
        why = world.measured.why[i]
        if world.scenario.on_robot_loss.action == "abort":
            raise RunAborted(f"{world.ids[i]} was lost: {why}")
        print(f"world: {world.ids[i]}: {why}", flush=True)
        world.lose(i, why)
        world.silenced.add(i)


def rejoin_heard(world: World, k: int, back: set[int]) -> None:
    """Robots lost because their bodies went silent rejoin at step k once their poses come
    again, if their processes are still there and ready (a robot lost because its process
    went stays lost, whatever its body says)."""
    for i in sorted(back & world.silenced):
        if world.ids[i] in world.alive and world.ids[i] in world.ready:
            world.silenced.discard(i)
            world.faults.rejoin(i, k)


def wait_until_started(world: World, timeout: float) -> None:
    """Until the orchestrator's start, the world's ready token declared once every robot and
    the orchestrator are connected."""
    began = time.monotonic()
    deadline = began + timeout
    ready_declared = False
    while not world.control.started:
        if world.control.stop_requested:
            raise RunAborted("stop requested before the start")
        unheard = world.bodies.report()["unheard"]
        if not ready_declared and time.monotonic() > deadline:    # ready: held is fine
            missing = sorted(set(world.ids) - world.alive)
            silent = f"; {', '.join(unheard)}" if unheard else ""
            raise RunAborted(f"not started after {timeout:.0f} s (not connected: "
                             f"{', '.join(missing) or 'none'}{silent})")
        if keys.ORCHESTRATOR not in world.alive and \
                time.monotonic() - began > ORCHESTRATOR_GRACE_S:
            raise RunAborted(f"the orchestrator is not there (not seen in "
                             f"{ORCHESTRATOR_GRACE_S:.0f} s)")
        if unheard and not ready_declared:     # said to the orchestrator, for its error
            world.reports.progress(0, detail=", ".join(unheard))
        if not ready_declared and {keys.ORCHESTRATOR, *world.ids} <= world.alive and \
                not unheard:
            world.transport.declare_token(keys.ready(world.run, keys.WORLD))
            ready_declared = True
        world.inbox.take(world.inbox.poll(0.05))


def wait_for_stop(world: World, timeout: float) -> None:
    """Stay until the orchestrator says stop (or goes away), so the robots hear the stop
    before they see the world leave, and end cleanly."""
    world.control.finished = True
    deadline = time.monotonic() + timeout
    while not world.control.stop_requested and time.monotonic() < deadline and \
            keys.ORCHESTRATOR in world.alive:       # nobody left to send the stop
        try:
            world.inbox.take(world.inbox.poll(0.05))
        except RunAborted:
            return


def follows_odometry(s: Scenario, backend: str) -> TickPhase | None:
    """Over ROS 2 with `ros2.tick: odometry` (the default), the realtime ticks' phase lock."""
    if backend == "simulated" or ros2_of(s).tick != "odometry":
        return None
    return TickPhase(s.dt)


def make_bodies(backend: str, s: Scenario, run: str, transport: Transport,
                lockstep: bool) -> Bodies:
    """`simulated` (the world's own unicycles) or `ros2` (robots over ROS 2)."""
    if backend == "simulated":
        return SimulatedBodies()
    from ros2.bodies import Ros2Bodies
    return Ros2Bodies(s, run, transport.wake, lockstep)


def main_world(s: Scenario, run: str, transport: Transport, out: Path, realtime: bool,
               start_timeout: float, frames: bool = False, pace: float = 0.0,
               backend: str = "simulated", ros2_publish: bool = False) -> int:
    """Run the world; whatever ends the run (its end, an error, a stop, SIGTERM/SIGINT, a bug)
    the trajectory of the steps done is saved, and real bodies are stopped first of all. A
    trajectory that cannot be written is the world's error, reported to the orchestrator by
    path and reason."""
    clock: Clock = RealtimeWorldClock(s.dt, len(s.robots), answer_early=backend != "simulated",
                                      phase=follows_odometry(s, backend)) \
        if realtime else LockstepWorldClock(s.dt / pace if pace > 0 else 0.0)
    stage = ReceivingStage(fault_schedule(s), realtime)
    bodies = make_bodies(backend, s, run, transport, not realtime)
    live_view = None
    try:
        if ros2_publish:
            from ros2.live_view import LiveView
            live_view = LiveView(s, run)
        world = World(s, run, transport, clock, stage, frames, bodies,
                      JournalWriter(out, list(s.robot_ids), s.dt), live_view)
        return _run_world(world, s, out, realtime, start_timeout)
    finally:
        with deferred_interrupts():
            bodies.stop(close=True)
        if live_view is not None:
            live_view.close()


def _run_world(world: World, s: Scenario, out: Path, realtime: bool, start_timeout: float) -> int:
    assert world.journal is not None
    status, detail, code = "done", "", 0
    raised: BaseException | None = None
    try:
        wait_until_started(world, start_timeout)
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
            world.bodies.stop()     # real robots stand still before anything else is done
            world.journal.append(world.trajectory)      # the last steps too, should the save fail
            problem = save_trajectory(out, world.trajectory.arrays())
            if problem is not None and world.journal.could_make_room_for(world.trajectory):
                # the journal holds every step and its space is what the .npz lacks
                world.journal.remove()
                problem = save_trajectory(out, world.trajectory.arrays())
    except KeyboardInterrupt as err:    # it held the signal until the trajectory was saved
        raised = raised or err
        problem, code = None, 130
    if problem is not None:
        status, detail, code = "error", problem, 1
        world.journal.close()           # it holds what could not be saved, if it is there
    else:
        world.journal.remove()
    body = {**world_stats(world), "log_write_errors": failed_log_writes()}
    try:
        (out / "stats").mkdir(exist_ok=True)
        write_json(out / "stats" / "world.json", body)
    except OSError:
        pass                        # the orchestrator gets them on the wire too
    world.reports.progress(world.trajectory.rows, status, detail, force=True)
    world.stats_pub.put(Stats(keys.WORLD, world.stats_pub.next_seq(), world.transport.now(),
                              json.dumps(body)))
    print(f"world: {status} after {world.trajectory.rows} steps {detail}".rstrip(), flush=True)
    if raised is not None:
        raise raised
    wait_for_stop(world, STOP_WAIT_S)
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
