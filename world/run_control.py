"""What the orchestrator's control messages have told the world: started (and when), held
before a step or at once, stopped."""

from __future__ import annotations

from dataclasses import dataclass

from protocol.wire.messages import Control


class StopRequested(Exception):
    """The orchestrator asked for the stop of a started run."""


@dataclass
class RunControl:
    start_wall: float
    """The run's start on the orchestrator's clock (the session's opening until it comes)."""
    started: bool = False
    finished: bool = False
    """The world has done its steps (and waits for the stop)."""
    stop_requested: bool = False
    hold_at: int | None = None
    """Lockstep: the orchestrator holds the run before this step (until its release)."""
    hold_now: bool = False
    """Lockstep: the orchestrator holds the run before the next step (a SIGUSR1)."""
    last_seq: int = 0
    """The last control message taken (each is taken once, in order)."""

    def obey(self, msg: Control) -> None:
        """A control message the verdict let through; StopRequested for the stop of a run
        that has started."""
        self.last_seq = msg.seq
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
                raise StopRequested()

    def held(self, k: int) -> bool:
        return self.hold_now or (self.hold_at is not None and k >= self.hold_at)
