"""Progress of long work (orchestrator/run/fleet_run.py ProgressLine): rate and ETA, and off a
terminal few plain lines without carriage returns."""

from __future__ import annotations

import io
import re

from orchestrator.run.progress import ProgressLine


def test_off_a_terminal_a_plain_line_at_the_first_step_and_each_quarter() -> None:
    out = io.StringIO()
    progress = ProgressLine(1000, True, stream=out, min_gap_s=0.0)
    for step in range(1, 1001):
        progress.show(step)
    progress.end()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert [int(line.split("/")[0]) for line in lines] == [1, 250, 500, 750, 1000]
    assert re.fullmatch(r"  1000/1000 steps \[\d\d:\d\d<00:00, .+step/s\]", lines[-1]), lines


def test_off_a_terminal_fast_progress_does_not_flood_the_log() -> None:
    out = io.StringIO()
    progress = ProgressLine(100_000, True, stream=out, unit="run")
    for step in range(1, 100_001):
        progress.show(step)
    progress.end()
    lines = out.getvalue().splitlines()
    assert len(lines) == 2, lines                   # the first step, then the end
    assert lines[0].startswith("  1/100000 runs [") and lines[1].startswith("  100000/100000 runs")


def test_resumed_work_counts_from_what_was_done_and_quiet_prints_nothing() -> None:
    out = io.StringIO()
    progress = ProgressLine(8, True, stream=out, unit="run", done=6, min_gap_s=0.0)
    progress.note("  [7/8] a: ok")
    progress.show(7)
    progress.show(8)
    progress.end()
    assert out.getvalue().splitlines()[0] == "  [7/8] a: ok"
    assert out.getvalue().splitlines()[-1].startswith("  8/8 runs [")
    quiet = io.StringIO()
    silent = ProgressLine(8, False, stream=quiet)
    silent.note("x")
    silent.show(3)
    silent.end()
    assert quiet.getvalue() == ""


def test_on_a_terminal_a_bar_with_rate_and_eta() -> None:
    import fcntl
    import os
    import pty
    import struct
    import termios
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    try:
        with open(slave, "w", closefd=False) as terminal:
            progress = ProgressLine(50, True, stream=terminal)
            assert progress.tty
            for step in range(1, 51):
                progress.show(step)
            progress.note("a note")
            progress.end()
            terminal.flush()
        # a pty hands its output over in chunks: read until the end has come (or 5 s)
        import select
        import time
        shown, deadline = "", time.monotonic() + 5.0
        while not ("a note" in shown and "50/50" in shown) and time.monotonic() < deadline:
            if select.select([master], [], [], 0.1)[0]:
                shown += os.read(master, 65536).decode(errors="replace")
    finally:
        os.close(master)
        os.close(slave)
    assert "\r" in shown and "a note" in shown
    assert re.search(r"100%\|.*\| 50/50 steps \[\d\d:\d\d<00:00, .+step/s\]", shown), shown
    zero = io.StringIO()
    assert not ProgressLine(5, True, stream=zero).tty     # not a terminal: plain lines
