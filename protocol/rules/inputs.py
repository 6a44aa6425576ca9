"""Which inputs a robot holds for step k: its neighbours' states (and the velocities it uses of
them) and, under faults, the sensing it measures with. One class per clock.

Lockstep (`LockstepInputs`): without faults a robot waits for every counted neighbour's state of
(k, round). Under network faults it uses, per neighbour, the newest state the link has delivered
by step k (`held_state`, latest value wins), with the velocity the stale-velocity fault names,
and a neighbour with nothing delivered yet is left out; it waits only until the held states have
physically arrived. The in-process engine calls `held_state` for every (robot, slot) with the
same arguments in the same order, so both pick the same messages.

Realtime (`RealtimeInputs`): latest value wins; the step is ready when every neighbour to wait
for has sent a state of this period, and at the fallback deadline it goes on with the latest.

Pure bookkeeping on messages already decoded and admitted: no clock is read, nothing is sent.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import NamedTuple, Protocol

from faults.base import Link
from faults.schedule import DeliveryTracker, FaultSchedule, VelocityHistory
from protocol.wire.messages import Sense, State

VELOCITY_MEMORY_STEPS = 64
"""Realtime stale velocity: how many steps of a neighbour's states are kept to pick from."""


class HeldState(NamedTuple):
    step: int
    """The step of the neighbour's state the receiver uses."""
    velocity_step: int
    """The step of the state whose carried velocity it uses (the stale-velocity fault)."""


def held_state(tracker: DeliveryTracker, schedule: FaultSchedule, velocities: VelocityHistory,
               link: Link, k: int, floor: int, sender_counted: bool) -> HeldState | None:
    """Lockstep under faults: the state a receiver uses of `link`'s sender at step k, None if
    it has nothing delivered or does not count the sender in (lost). `floor`: the first step of
    the receiver's session (it holds nothing older). The tracker is asked either way: what it
    holds for a sender that is away is what it goes back to."""
    held = tracker.newest(link, k, floor)
    if held is None or not sender_counted:
        return None
    age = schedule.decide(link, held).velocity_age_steps
    return HeldState(held, velocities.source(link, held, age))


@dataclass(frozen=True)
class Inputs:
    """What the law of one step takes from the neighbours (in slot order)."""

    states: list[State]
    velocities: list[tuple[float, float]]
    weights: list[float]


class FaultCounter(Protocol):
    """Where the receiving stage counts what faults did (`faults.receiving_stage.ReceivingStage.count`)."""

    def count(self, what: str, n: int = 1) -> None: ...


_NONE_IN: dict[str, State] = {}
"""The states of a (step, round) none of which has come (read only)."""


class LockstepInputs:
    def __init__(self, receiver: str, neighbours: list[tuple[str, float]],
                 schedule: FaultSchedule, tracker: Callable[[], DeliveryTracker],
                 counter: FaultCounter, initial: Sense) -> None:
        """`tracker()`: the receiving stage's current delivery tracker (a new session has a
        new one); `initial`: what the robot measures before any sensing is delivered."""
        self.ids = [nid for nid, _ in neighbours]
        self.weight = {nid: w for nid, w in neighbours}
        self.schedule = schedule
        self.faulty = bool(schedule)
        self.tracker = tracker
        self.counter = counter
        self.initial = initial
        self.links = {nid: Link("state", nid, receiver) for nid in self.ids}
        self.sense_link = Link("sense", "world", receiver)
        self.states: dict[tuple[int, int], dict[str, State]] = {}     # without faults
        self.received: dict[str, dict[int, State]] = {nid: {} for nid in self.ids}
        self.senses: dict[int, Sense] = {}
        self.velocities = VelocityHistory()
        self.first_step: int | None = None

    def restart(self) -> None:
        """A new session holds no message from before."""
        self.states.clear()
        for held in self.received.values():
            held.clear()
        self.senses.clear()
        self.velocities = VelocityHistory()
        self.first_step = None

    # --- states -----------------------------------------------------------------------------

    def offer(self, msg: State, at: tuple[int, int], link: Link | None = None) -> str | None:
        """A neighbour's state arrived while the robot is at (step, round) `at`; the reason it
        is refused (`stale`), or None. (`link`: realtime's delay line; lockstep has none.)"""
        if self.faulty:
            by_step = self.received[msg.sender]
            if msg.step not in by_step:           # a copy is applied once
                by_step[msg.step] = msg
                decision = self.schedule.decide(self.links[msg.sender], msg.step)
                self.counter.count("dropped", decision.drop)
                self.counter.count("delayed", decision.delay_steps > 0 and not decision.drop)
                self.counter.count("stale_velocity", decision.velocity_age_steps > 0)
            return None
        if (msg.step, msg.round) < at:
            return "stale"
        self.states.setdefault((msg.step, msg.round), {})[msg.sender] = msg
        return None

    def ready(self, k: int, round_: int,
              counted: Callable[[str], bool] | None) -> Inputs | None:
        """The inputs of (k, round_) if they are all in, else None (wait). `counted(nid)`:
        whether the robot counts that neighbour in at this step (None: every one)."""
        if self.faulty:
            return self._held_inputs(k, counted or (lambda nid: True))
        got = self.states.get((k, round_), _NONE_IN)
        active = self.ids if counted is None else [nid for nid in self.ids if counted(nid)]
        for nid in active:
            if nid not in got:
                return None
        for key in [key for key in self.states if key <= (k, round_)]:
            del self.states[key]
        used = [got[nid] for nid in active]
        return Inputs(used, [st.alpha_dot for st in used], [self.weight[nid] for nid in active])

    def _held_inputs(self, k: int, counted: Callable[[str], bool]) -> Inputs | None:
        tracker = self.tracker()
        used: list[tuple[str, State, State]] = []
        for nid in self.ids:
            held = held_state(tracker, self.schedule, self.velocities, self.links[nid], k,
                              self.first_step or 0, counted(nid))
            if held is None:
                continue
            state = self.received[nid].get(held.step)
            if state is None:
                return None                      # sent, not here yet
            source = self.received[nid].get(held.velocity_step)
            used.append((nid, state, source if source is not None else state))
        self._prune(k, tracker)
        return Inputs([st for _, st, _ in used], [src.alpha_dot for _, _, src in used],
                      [self.weight[nid] for nid, _, _ in used])

    def _prune(self, k: int, tracker: DeliveryTracker) -> None:
        """Keep what a later step may still hold: the delay horizon, the newest delivered, and
        the velocities the stale-velocity fault may ask for (it picks among states already
        held)."""
        keep_from = k - self.schedule.horizon - 1
        for nid, by_step in self.received.items():
            link = self.links[nid]
            # the one the link holds now (a neighbour that was away may come back to it)
            needed = set(self.velocities.used.get(link, [])) | {tracker.last.get(link)}
            for step in [m for m in by_step if m < keep_from and m not in needed]:
                del by_step[step]

    def absent_senders(self, absent: list[str], k: int) -> None:
        """Neighbours the world leaves out of step k sent nothing of it: under faults, no link
        may deliver a state of theirs from this step."""
        if self.faulty:
            tracker = self.tracker()
            for nid in absent:
                tracker.mark_unsent(self.links[nid], k)

    # --- sensing ----------------------------------------------------------------------------

    def measurement(self, msg: Sense, content_lost: bool,
                    sensor_fault: Callable[[Link, Sense], Sense]) -> Sense:
        """Under faults: the newest sensing the link has delivered by this step (`msg` is this
        step's, the step clock), as the sensor fault leaves it; the start pose before any."""
        if not self.faulty:
            return msg
        k = msg.step
        if self.first_step is None:
            self.first_step = k
        if not content_lost:
            self.senses[k] = msg
        held = self.tracker().newest(self.sense_link, k, self.first_step)
        self.counter.count("sense_stale", held != k)
        for step in [m for m in self.senses if m < k - self.schedule.horizon - 1 and m != held]:
            del self.senses[step]
        if held is None:
            return self.initial
        return sensor_fault(self.sense_link, self.senses[held])


class RealtimeInputs:
    def __init__(self, receiver: str, neighbours: list[tuple[str, float]],
                 schedule: FaultSchedule) -> None:
        self.sense_link = Link("sense", "world", receiver)
        self.ids = [nid for nid, _ in neighbours]
        self.weight = {nid: w for nid, w in neighbours}
        self.schedule = schedule
        self.latest: dict[str, State] = {}
        self.history: dict[str, dict[int, State]] = {nid: {} for nid in self.ids}

    def restart(self) -> None:
        self.latest.clear()
        for held in self.history.values():
            held.clear()

    def absent_senders(self, absent: list[str], k: int) -> None:
        """Realtime has no step to hold messages at: a neighbour left out is not waited for."""

    def measurement(self, msg: Sense, content_lost: bool,
                    sensor_fault: Callable[[Link, Sense], Sense]) -> Sense:
        """The sensing as it arrived, through the sensor fault if there are faults."""
        return sensor_fault(self.sense_link, msg) if self.schedule else msg

    def offer(self, msg: State, at: tuple[int, int], link: Link | None = None) -> str | None:
        """A state as the receiving stage delivers it, the robot at (step, round) `at`; `link`:
        the link whose delay line released it (None: no faults). A stale velocity fault swaps
        in the velocity of an older state of the same neighbour. Nothing is refused: latest
        value wins."""
        now_step = at[0]
        if link is not None:
            by_step = self.history[msg.sender]
            by_step[msg.step] = msg
            age = self.schedule.decide(link, msg.step).velocity_age_steps
            if age > 0:
                older = [m for m in by_step if m <= msg.step - age]
                if older:
                    msg = replace(msg, alpha_dot=by_step[max(older)].alpha_dot)
            for step in [m for m in by_step if m < now_step - VELOCITY_MEMORY_STEPS]:
                del by_step[step]
        held = self.latest.get(msg.sender)
        if held is None or (msg.step, msg.round) >= (held.step, held.round):
            self.latest[msg.sender] = msg
        return None

    def ready(self, step: int, active: list[str]) -> Inputs | None:
        """Every neighbour to wait for has sent a state of this period: the inputs, else None."""
        latest = self.latest
        for n in active:            # a loop that stops at the first one missing: every turn
            st = latest.get(n)      # asks this
            if st is None or st.step < step:
                return None
        return self._inputs(active)

    def fallback(self, active: list[str]) -> Inputs | None:
        """At the deadline: the latest of each (None if one has sent nothing yet)."""
        if all(n in self.latest for n in active):
            return self._inputs(active)
        return None

    def _inputs(self, active: list[str]) -> Inputs:
        used = [self.latest[n] for n in active]
        return Inputs(used, [st.alpha_dot for st in used], [self.weight[n] for n in active])
