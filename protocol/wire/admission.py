"""Which (step, round) a receiver accepts: a well-formed, authentic message can still be one that
no honest sender can have sent now, and one such message must never pin a loop.

Every state, command and sensing names the step (and exchange round) it belongs to. A sender
makes exactly one message per (step, round), in increasing order, and reliable links keep that
order, so a receiver can bound what it accepts from each sender:

- `out_of_range`: outside the run (step not in [0, steps), round not in [1, max_round]);
- `ahead`: later than the receiver knows the run can be (the world's current step; for a robot,
  one step past its own in lockstep, or the wall clock's period plus a little slack in realtime);
  latencies only ever make messages older, so nothing honest is ever ahead;
- `duplicate` / `stale`: the same as, or older than, the newest one this receiver has already
  taken from that sender on that key.

Pure: the processes keep the `newest` map and say what is the latest they allow.
"""

from __future__ import annotations

import math

REALTIME_SLACK_S = 0.25
"""How far ahead of a robot's own clock a realtime message may be (clock reading differences,
a sender that woke up first)."""


def verdict(step: int, round_: int, *, steps: int, max_round: int,
            newest: tuple[int, int] | None, latest_allowed: int | None) -> str | None:
    """None if the receiver takes the message, else the reason it is rejected."""
    if not 0 <= step < steps or not 1 <= round_ <= max_round:
        return "out_of_range"
    if latest_allowed is not None and step > latest_allowed:
        return "ahead"
    if newest is not None:
        if (step, round_) == newest:
            return "duplicate"
        if (step, round_) < newest:
            return "stale"
    return None


CONTROL_COMMANDS = ("start", "stop", "hold", "release")


def control_verdict(command: str, *, sender_present: bool, started: bool, seq: int = 1,
                    last_seq: int = 0) -> str | None:
    """None if a process acts on the orchestrator's control message (the first `start`, a
    `stop`, a `hold` or `release`), else the reason it is rejected: `sender_absent` when its
    one sender's liveliness token is not there (whoever sent it, it was not the orchestrator),
    `duplicate` for a sequence number not past the last one taken (`last_seq`: a captured
    `hold` put again would hold the run again), `unexpected` for any other command or a second
    start. The robot and the world both take control this way (a robot has nothing to do on a
    hold: the world holds the step)."""
    if not sender_present:
        return "sender_absent"
    if seq <= last_seq:
        return "duplicate"
    if command not in CONTROL_COMMANDS or (command == "start" and started):
        return "unexpected"
    return None


def realtime_slack_steps(dt: float) -> int:
    """How many periods of dt [s] a realtime message may be ahead (`REALTIME_SLACK_S`, and at
    least two)."""
    return max(2, math.ceil(REALTIME_SLACK_S / dt))


def realtime_latest_step(now: float, start_wall: float | None, dt: float,
                         slack: int | None = None) -> int | None:
    """The latest step a realtime message may carry at wall time `now` [s] of a run that started
    at `start_wall` [s] with period dt [s] (None before the start is known); `slack`:
    `realtime_slack_steps(dt)`, given by a caller that asks for every message."""
    if start_wall is None:
        return None
    if slack is None:
        slack = realtime_slack_steps(dt)
    return math.floor((now - start_wall) / dt) + slack


class Admission:
    """The newest (step, round) taken per key, and the verdict on the next one."""

    def __init__(self, steps: int, max_round: int) -> None:
        self.steps = steps
        self.max_round = max_round
        self.newest: dict[str, tuple[int, int]] = {}

    def admit(self, key: str, step: int, round_: int, latest_allowed: int | None) -> str | None:
        """The verdict; a message that is taken becomes the newest of its key."""
        newest = self.newest.get(key)
        taken = (step, round_)
        # the usual case first, written out (every message of every process comes here):
        # `verdict` is None exactly when all of this holds
        if 0 <= step < self.steps and 1 <= round_ <= self.max_round and \
                (latest_allowed is None or step <= latest_allowed) and \
                (newest is None or taken > newest):
            self.newest[key] = taken
            return None
        return verdict(step, round_, steps=self.steps, max_round=self.max_round,
                       newest=newest, latest_allowed=latest_allowed)
