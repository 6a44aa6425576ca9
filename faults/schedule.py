"""A scenario's faults over time, and what a receiver holds at each lockstep step.

`FaultSchedule.decide(link, step)` combines every fault whose window contains the step's time
and whose link filter matches. In lockstep the message of step m on a link is delivered at step
m + delay_steps(m) unless dropped or corrupted (the decoder rejects it); `DeliveryTracker.newest(
link, k)` is the newest message step delivered by step k (the receiver uses that one: latest
value wins). Both the robot processes and
the in-process engine call these with the same arguments in the same order, so they agree.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable
from dataclasses import dataclass, field

from faults.base import DELIVER, Delivery, Fault, Link, MessageView, make, parameter_names
from faults.corruption import apply_flips
from faults.spec import FaultPlan, FaultSpec

SEED_STRIDE = 7919
"""Fault i of a scenario is seeded with seed + i * SEED_STRIDE (independent streams)."""


@dataclass
class FaultSchedule:
    dt: float
    entries: list[tuple[FaultSpec, Fault]]
    horizon: int
    """No message is delayed by more than this many steps."""
    _cache: dict[Link, dict[int, Delivery]] = field(default_factory=dict, repr=False)
    """Each link's decisions by step (a link is hashed once per lookup, not with the step)."""
    _touches: dict[Link, bool] = field(default_factory=dict, repr=False)
    sizes: Callable[[Link], int] | None = None
    """A message's size on the wire by its link (for the faults that see their message)."""
    _past: dict[tuple[int, Link], list[tuple[int, Delivery]]] = field(default_factory=dict,
                                                                     repr=False)
    """What each fault that sees its message decided on each link, in step order."""

    @classmethod
    def from_scenario(cls, s: FaultPlan,
                      sizes: Callable[[Link], int] | None = None) -> "FaultSchedule":
        """`sizes`: each link's message size on the wire, which a fault that sees its message
        needs (`protocol.rules.sizes.fault_schedule` gives it)."""
        entries, horizon = [], 0
        for i, spec in enumerate(s.faults):
            params = dict(spec.params)
            params.setdefault("seed", s.seed + i * SEED_STRIDE)
            if "dt_s" in parameter_names(spec.model):  # it counts its delays in whole steps
                params.setdefault("dt_s", s.dt)
            fault = make(spec.model, **params)
            if fault.sees_message and sizes is None:
                raise ValueError(f"fault {spec.model!r} sees the size of each message: its "
                                 f"schedule needs the messages' sizes")
            horizon = max(horizon, fault.horizon_steps(s.dt))
            entries.append((spec, fault))
        return cls(s.dt, entries, horizon, sizes=sizes)

    def __bool__(self) -> bool:
        return bool(self.entries)

    def decide(self, link: Link, step: int) -> Delivery:
        decided = self._cache.get(link)
        if decided is None:
            decided = self._cache[link] = {}
        elif step in decided:
            return decided[step]
        t = step * self.dt
        out = DELIVER
        for i, (spec, fault) in enumerate(self.entries):
            # the window and the filters inline (`_acts`): this runs for every link and step
            if not spec.start <= t < spec.stop or link.kind not in spec.kinds:
                continue
            if spec.senders and link.sender not in spec.senders:
                continue
            if spec.receivers and link.receiver not in spec.receivers:
                continue
            if fault.sees_message:
                out = out.combine(self._decide_seeing(i, spec, fault, link, step))
            else:
                out = out.combine(fault.decide(link, step, step))
        decided[step] = out
        return out

    def _acts(self, spec: FaultSpec, link: Link, step: int) -> bool:
        if not spec.start <= step * self.dt < spec.stop or link.kind not in spec.kinds:
            return False
        if spec.senders and link.sender not in spec.senders:
            return False
        return not spec.receivers or link.receiver in spec.receivers

    def _decide_seeing(self, i: int, spec: FaultSpec, fault: Fault, link: Link,
                       step: int) -> Delivery:
        """A fault that sees its message, told its size and its past on the link: every
        earlier step of its window is decided first, in order, whatever order the receiver
        asks in."""
        past = self._past.setdefault((i, link), [])
        for earlier, decision in reversed(past):
            if earlier == step:
                return decision
            if earlier < step:
                break
        assert self.sizes is not None
        size = self.sizes(link)
        first = past[-1][0] + 1 if past else self._window_start(spec)
        for k in range(first, step + 1):
            if self._acts(spec, link, k):
                view = MessageView(size, past)
                past.append((k, fault.decide(link, k, k, view)))  # type: ignore[call-arg]
        return past[-1][1]

    def _window_start(self, spec: FaultSpec) -> int:
        """The first step in the fault's window."""
        k = max(0, int(spec.start / self.dt) - 1)
        while k * self.dt < spec.start:
            k += 1
        return k

    def touches(self, link: Link) -> bool:
        """Whether any fault may act on `link` at some step (else `decide` delivers every
        message on time)."""
        touched = self._touches.get(link)
        if touched is None:
            touched = self._touches[link] = any(
                link.kind in spec.kinds and (not spec.senders or link.sender in spec.senders)
                and (not spec.receivers or link.receiver in spec.receivers)
                for spec, _ in self.entries)
        return touched

    def corrupted(self, link: Link, step: int, payload: bytes,
                  check: Callable[[bytes], str | None]) -> str | None:
        """The receiving stage's corruption: if the fault flips bits of this message, flip them
        in `payload` and return what `check` (the decoder) says of it: the reason it was
        rejected, or "undetected" if it decoded (CRC-32 makes that impossible for up to 3 bits).
        None: not corrupted."""
        flips = self.decide(link, step).flip_bits
        if not flips:
            return None
        return check(apply_flips(payload, flips)) or "undetected"


def lost_in_transit(d: Delivery) -> bool:
    """Dropped, or corrupted (rejected by the decoder): the receiver never gets its content."""
    return d.drop or bool(d.flip_bits)


@dataclass
class DeliveryTracker:
    """The newest message step each link has delivered; call `newest` for k = 0, 1, 2, ..."""

    schedule: FaultSchedule
    last: dict[Link, int | None] = field(default_factory=dict)
    unsent: set[tuple[Link, int]] = field(default_factory=set)

    def mark_unsent(self, link: Link, step: int) -> None:
        """The sender was not part of the run at this step (lost: killed or frozen), so there
        is no message of that step to deliver, whatever the faults would have done to it."""
        self.unsent.add((link, step))

    def newest(self, link: Link, k: int, floor: int = 0) -> int | None:
        """`floor`: the receiver holds nothing older (a restarted process starts empty)."""
        if k >= floor and not self.schedule.touches(link) and (link, k) not in self.unsent:
            self.last[link] = k     # every message on time: step k's is the newest
            return k
        best = self.last.get(link)
        if best is not None and best < floor:
            best = None
        start = max(floor, k - self.schedule.horizon)
        if best is not None:        # nothing older than the newest delivered can replace it
            start = max(start, best + 1)
        for m in range(start, k + 1):
            d = self.schedule.decide(link, m)
            if (not lost_in_transit(d) and m + d.delay_steps <= k and (best is None or m > best)
                    and (link, m) not in self.unsent):
                best = m
        self.last[link] = best
        return best


@dataclass
class VelocityHistory:
    """Stale neighbour velocity: the receiver remembers the states it used (by step) and, when
    told to use a velocity `age` steps older, takes the newest used state at least that old."""

    used: dict[Link, list[int]] = field(default_factory=dict)

    def source(self, link: Link, step: int, age: int) -> int:
        """The step of the state whose velocity to use (its alpha_dot is from step - 1)."""
        steps = self.used.setdefault(link, [])
        if not steps or steps[-1] != step:
            steps.append(step)
        if age <= 0:
            return step
        at = bisect.bisect_right(steps, step - age) - 1
        return steps[at] if at >= 0 else steps[0]
