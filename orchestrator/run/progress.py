"""Progress of long work on the terminal or in a log: a run's steps, a sweep's runs."""

from __future__ import annotations

import os
import sys
import time
from typing import Any, TextIO


PLAIN_INTERVAL_S = 10.0
"""Off a terminal, between the quarters, a plain progress line once this long has passed since
the last one."""


PLAIN_MIN_GAP_S = 2.0
"""Off a terminal, never two plain progress lines closer than this (but the last one)."""


def _terminal_columns(stream: TextIO) -> int:
    """The width of the terminal `stream` writes to; 0 for anything else (including a terminal
    of no size, where a bar would show nothing)."""
    try:
        return os.get_terminal_size(stream.fileno()).columns if stream.isatty() else 0
    except (OSError, ValueError, AttributeError):
        return 0


class ProgressLine:
    """Progress of `steps` steps (or runs: `unit`) with rate and ETA, by tqdm. On a terminal, a
    bar redrawn in place; elsewhere (a log, a pipe, CI) plain lines without carriage returns, one
    at the first step and at each quarter done, one `interval_s` after the last in between,
    never two within `min_gap_s`, and the last state at the `end`. `note(text)` prints a line
    above the bar. A second one opened while one is shown (a run's steps inside a sweep) goes
    below it and is cleared when it ends."""

    def __init__(self, steps: int, enabled: bool, *, unit: str = "step", done: int = 0,
                 stream: TextIO | None = None, interval_s: float = PLAIN_INTERVAL_S,
                 min_gap_s: float = PLAIN_MIN_GAP_S) -> None:
        self.steps = max(steps, 1)
        self.enabled = enabled
        self.unit = unit
        self.interval_s = interval_s
        self.min_gap_s = min_gap_s
        self.stream = stream or sys.stderr
        self.tty = _terminal_columns(self.stream) > 0
        self.done = self.initial = done
        self.started = time.monotonic()
        self.printed_done = done
        self.printed_at = -float("inf")
        self.bar: Any = None
        if enabled and self.tty:
            from tqdm import tqdm
            self.bar = tqdm(total=self.steps, initial=done, unit=unit, file=self.stream,
                            bar_format="  {percentage:3.0f}%|{bar}| " + self._counts(),
                            mininterval=0.5, dynamic_ncols=True, leave=None)

    def _counts(self) -> str:
        return f"{{n_fmt}}/{{total_fmt}} {self.unit}s [{{elapsed}}<{{remaining}}, {{rate_fmt}}]"

    def show(self, step: int) -> None:
        if not self.enabled or step == self.done:
            return
        if self.bar is not None:
            self.bar.update(step - self.done)
            self.done = step
            return
        self.done = step
        now = time.monotonic()
        quarter = step * 4 // self.steps > self.printed_done * 4 // self.steps
        if (quarter or now - self.printed_at >= self.interval_s) and \
                now - self.printed_at >= self.min_gap_s:
            self._plain(now)

    def _plain(self, now: float) -> None:
        from tqdm import tqdm
        line = tqdm.format_meter(self.done, self.steps, now - self.started, unit=self.unit,
                                 initial=self.initial, bar_format="  " + self._counts())
        print(line, file=self.stream, flush=True)
        self.printed_done, self.printed_at = self.done, now

    def note(self, text: str, always: bool = False) -> None:
        """A line of its own, above the bar on a terminal (`always`: even when not shown)."""
        if not self.enabled:
            if always:
                print(text, file=self.stream, flush=True)
            return
        if self.bar is not None:
            self.bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def end(self) -> None:
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        elif self.done != self.printed_done:
            self._plain(time.monotonic())
