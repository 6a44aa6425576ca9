"""Holding a lockstep run: `fleet run --hold` (before its start), `--hold-at STEP`, and
SIGUSR1 while it runs.

Before its start, every process is connected and ready and waits for the start. Mid-run a held
run stops between two steps: the world waits before the step, every robot waits for its
sensing (in lockstep a robot waits as long as it takes), and nothing of the run's result
changes. An operator uses it to start real robots together or to look at a formation
mid-run; a test uses it to line a run up with something else (an intruder, a host's loss)
without betting on how fast the machine steps. Each SIGUSR1 to the orchestrator starts a run
held before its start, releases a held run, or holds a running one before its next step; a
release also drops a hold still planned by `--hold-at`.
"""

from __future__ import annotations

import signal
from typing import Any

TOGGLE = "toggle"
"""A SIGUSR1: release the run if it is held (or a hold was asked for), else hold it."""
RELEASE = "release"
"""Release the run, held or not yet (from code: a hook of the run, a test)."""


class HoldSwitch:
    """The orchestrator's side: where the run is first held, and the requests not yet acted
    on, in order (appended by the signal handler, taken by the run loop: a handler sends
    nothing itself)."""

    def __init__(self, at: int | None = None, before_start: bool = False) -> None:
        self.at = at
        """Hold the run before this step from the start (0: before its first step), or None."""
        self.before_start = before_start
        """Hold the run before its start: every process ready, none started."""
        self._requests: list[str] = []     # appended whole: atomic against the handler
        self._previous: Any = None

    def install(self) -> None:
        """Take SIGUSR1 (the main thread only, as for any signal handler)."""
        self._previous = signal.signal(signal.SIGUSR1, self._on_signal)

    def uninstall(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGUSR1, self._previous)
            self._previous = None

    def _on_signal(self, _signum: int, _frame: object) -> None:
        self._requests.append(TOGGLE)

    def toggle(self) -> None:
        """What a SIGUSR1 does, from code."""
        self._requests.append(TOGGLE)

    def release(self) -> None:
        """Release the run: the planned hold, or the one it is in."""
        self._requests.append(RELEASE)

    def take(self, most: int | None = None) -> list[str]:
        """The requests since the last call (at most `most` of them), oldest first."""
        taken = len(self._requests) if most is None else min(most, len(self._requests))
        requests = self._requests[:taken]
        del self._requests[:taken]
        return requests
