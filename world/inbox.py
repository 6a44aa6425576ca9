"""What comes to the world: commands (decoded, admitted, through the receiving stage, which
returns a verdict on each), the orchestrator's control messages, and liveliness (a robot lost,
a robot ready again, the orchestrator gone)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from faults.base import Link
from faults.receiving_stage import ReceivingStage
from protocol.scenario.spec import Scenario
from protocol.session.transport import LivelinessChange, Sample, Transport
from protocol.wire import keys
from protocol.wire.admission import Admission, control_verdict
from protocol.wire.messages import Command, Control
from world.clock import RunAborted
from world.process_faults import ProcessFaults
from world.run_control import RunControl, StopRequested


class WorldInbox:
    def __init__(self, s: Scenario, run: str, transport: Transport, stage: ReceivingStage,
                 faults: ProcessFaults, rejoins_on_ready: bool, lose: Callable[[int], None],
                 command_came: Callable[[int], None]) -> None:
        """`lose(i)`: go on without robot i; `command_came(i)`: a command of robot i came."""
        self.scenario = s
        self.run = run
        self.transport = transport
        self.stage = stage
        self.faulty = bool(stage)   # without faults the stage passes every command as it is
        self.faults = faults
        self.rejoins_on_ready = rejoins_on_ready
        self.lose = lose
        self.command_came = command_came
        self.index = {rid: i for i, rid in enumerate(s.robot_ids)}
        self.command_senders = {keys.command(run, rid): rid for rid in s.robot_ids}
        """Each robot's command key and its id (a key not here is no robot of the run's)."""
        self.cmd_links = [Link("cmd", rid, keys.WORLD) for rid in s.robot_ids]
        self.admission = Admission(s.steps, s.controller.exact_max_rounds
                                   if s.controller.neighbour_velocity == "exact" else 1)
        self.control = RunControl(transport.now())
        self.alive: set[str] = set()
        self.ready: set[str] = set()
        self.sessions: dict[str, int] = {}
        """Robot -> the newest session a thawed robot said it rejoined on (`keys.rejoined`)."""
        self.step = 0
        """The step whose sensing went out last: nothing honest is ahead of it."""
        self.command_ages: list[float] = []
        self.decode_s = 0.0
        """The time spent checking and decoding commands (the step's `receive` phase)."""

    def take(self, item: Sample | LivelinessChange | None) -> list[Command]:
        """Bookkeeping for one inbox item; returns the commands that arrived (this one, if it
        was one the receiving stage lets through now, and those its delay line releases)."""
        arrived: list[Command] = []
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

    def poll(self, timeout: float) -> Any:
        """The next item, waiting up to `timeout` (None if none came, or the transport was
        woken); a robot's token reported gone is asked about first (`confirmed`)."""
        return self.confirmed(self.transport.poll(timeout))

    def queued(self) -> bool:
        """Whether an item is waiting already."""
        return not self.transport.inbox.empty()

    def reject_stale(self, sender: str) -> None:
        """A command of `sender` for a step or round no longer collected."""
        self.transport.reject(keys.command(self.run, sender), "stale")

    def confirmed(self, item: Any) -> Any:
        """`item`, or for a robot's alive or ready token reported gone during the run, the
        change with `back`: whether Zenoh says the token is up all the same. A thawed robot's
        old session comes back to life for a moment and drops its tokens when the robot
        closes it, after its new session's are up: believed, that drop lost the robot for
        nothing, and its neighbours, told it was back, waited for it. Asked in the world's
        thread: the reply comes through Zenoh's, which must not be held."""
        if not isinstance(item, LivelinessChange) or item.alive or not (
                "/alive/" in item.key or "/ready/" in item.key):
            return item
        who = keys.last_chunk(item.key)
        if who not in self.index or not self.control.started or self.control.finished:
            return item
        return replace(item, back=self.transport.token_alive(item.key))

    def on_liveliness(self, item: LivelinessChange) -> None:
        who = keys.last_chunk(item.key)
        running = self.control.started and not self.control.finished and who in self.index
        if not item.alive and item.back:
            print(f"world: {who}'s token was reported gone but is up: not lost", flush=True)
            return
        if "/rejoined/" in item.key:
            robot, session = item.key.split("/")[-2:]
            if item.alive and robot in self.index:
                self.sessions[robot] = max(self.sessions.get(robot, 0), int(session))
            return
        if "/ready/" in item.key:
            (self.ready.add if item.alive else self.ready.discard)(who)
            if item.alive and self.rejoins_on_ready and running and \
                    self.faults.members.is_lost(self.index[who]):
                # realtime: back from the next tick on
                self.faults.rejoin(self.index[who], self.step)
            return
        if item.alive:
            self.alive.add(who)
            return
        self.alive.discard(who)
        if who == keys.ORCHESTRATOR:
            raise RunAborted("the orchestrator disappeared")
        if running and not self.faults.members.is_lost(self.index[who]):
            if self.scenario.on_robot_loss.action == "abort":
                raise RunAborted(f"{who} disappeared (its liveliness token was dropped)")
            self.lose(self.index[who])

    def receive_control(self, item: Sample) -> None:
        msg = self.transport.decode(item, Control, keys.ORCHESTRATOR)
        if not isinstance(msg, Control):
            return
        reason = control_verdict(msg.command, sender_present=keys.ORCHESTRATOR in self.alive,
                                 started=self.control.started, seq=msg.seq,
                                 last_seq=self.control.last_seq)
        if reason is not None:
            self.transport.reject(item.key, reason)
            return
        try:
            self.control.obey(msg)
        except StopRequested:
            raise RunAborted("stop requested") from None

    def receive_command(self, item: Sample) -> Command | None:
        """A command decoded, admitted and through the receiving stage, if it arrived now."""
        robot = self.command_senders.get(item.key)
        if robot is None:
            self.transport.count_received(item.key)
            self.transport.reject(item.key, "unknown_robot")
            return None
        began = time.perf_counter()
        msg = self.transport.decode(item, Command, robot)
        self.decode_s += time.perf_counter() - began
        if not isinstance(msg, Command):
            return None
        # nothing honest is ahead of the step whose sensing went out, and a robot sends
        # each (step, round) once, in order: one forged command cannot pin a robot
        reason = self.admission.admit(item.key, msg.step, msg.round, self.step)
        if reason is not None:
            self.transport.reject(item.key, reason)
            return None
        arrived = True
        if self.faulty:                  # without faults the stage passes it as it is
            # Corruption: the content is lost (the tracker never delivers it, like a drop). In
            # lockstep the arrival still counts for the step's barrier, and the recording (an
            # observer, like the in-process engine's) still shows what the robot commanded.
            verdict = self.stage.receive(
                msg, item.payload, self.cmd_links[self.index[robot]],
                lambda raw: self.transport.verdict(raw, Command, robot, item.key))
            if verdict.rejected is not None:
                self.transport.reject(item.key, verdict.rejected)
            if verdict.content_lost and not verdict.arrived:
                return None
            arrived = verdict.arrived
        self.command_ages.append(item.received - msg.sent)
        self.command_came(self.index[robot])
        return msg if arrived else None
