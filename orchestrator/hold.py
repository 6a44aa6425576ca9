"""Holding a lockstep run: `fleet run --hold` (before its start), `--hold-at STEP`, and
SIGUSR1 while it runs.

Before its start, every process is connected and ready and waits for the start. Mid-run a held
run stops between two steps: the world waits before the step, every robot waits for
its sensing (in lockstep a robot waits as long as it takes), and nothing of the run's result
changes. An operator uses it to start real robots together or to look at a formation
mid-run; a test uses it to line a run up with something else (an intruder, a host's loss)
without betting on how fast the machine steps. Each SIGUSR1 to the orchestrator releases a
held run, or holds a running one before its next step.
"""

from __future__ import annotations

import signal
from typing import Any


class HoldSwitch:
    """The orchestrator's side: where the run is first held, and the SIGUSR1s not yet acted on
    (counted in the handler, acted on by the run loop: a handler sends nothing itself)."""

    def __init__(self, at: int | None = None, before_start: bool = False) -> None:
        self.at = at
        """Hold the run before this step from the start (0: before its first step), or None."""
        self.before_start = before_start
        """Hold the run before its start: every process ready, none started."""
        self._signals: list[int] = []     # appended by the handler, atomic against it
        self.requested = at is not None or before_start
        """A hold was asked for and not released since."""
        self._previous: Any = None

    def install(self) -> None:
        """Count SIGUSR1 (the main thread only, as for any signal handler)."""
        self._previous = signal.signal(signal.SIGUSR1, self._on_signal)

    def uninstall(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGUSR1, self._previous)
            self._previous = None

    def _on_signal(self, signum: int, _frame: object) -> None:
        self._signals.append(signum)

    def toggle(self) -> None:
        """What a SIGUSR1 does, from code (a hook of the run, a test)."""
        self._signals.append(signal.SIGUSR1)

    def toggles(self) -> list[str]:
        """The control commands the signals since the last call ask for, in order."""
        taken = len(self._signals)
        del self._signals[:taken]
        commands = []
        for _ in range(taken):
            self.requested = not self.requested
            commands.append("hold" if self.requested else "release")
        return commands
