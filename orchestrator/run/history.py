"""`history.jsonl`: what happened in a run, one JSON object a line, written as it happens.

A fleet run opens the file in its run folder (the staging folder while the run is under way,
orchestrator/outputs/results.py) before anything starts and appends to it as things happen:

* `{"event": "fault", ...}`: each network fault of the scenario (model, parameters, filters,
  window), first, as the fault layer will apply them: the plan;
* `{"event": "nemesis", "type": "invoke" | "ok" | "fail", "action": ..., ...}`: each operation
  of the nemesis (orchestrator/run/nemesis.py) on a process when it starts and when it
  completes, with what was done (signal, pid, process state, result);
* `{"event": "nemesis", "type": "invoke" | "ok", "action": "network_fault", "f": "start" |
  "end", "fault": i, ...}`: each network fault as typed operations too, like the process
  operations: an `invoke` and its `ok` of `f: start` when the run reaches the step its window
  opens, and of `f: end` at the step it closes (what: model and parameters; whom: kinds of link,
  senders, receivers; `at`, `step`: the scheduled time and step). Both come at once: the fault
  layer of every receiver applies the window from the schedule, a pure function of the step,
  so there is nothing that could fail. A window still open when the run ends closes there,
  with `"reason": "the run ended"`. (Histories written before carried one entry per edge,
  `type: start | end`; the checker reads both.)
* `{"event": "nemesis_refused", ...}`: a request the nemesis did not carry out, and why;
* `{"event": "process_exit", ...}`: a robot process that ended by itself during the run;
* at the end, from what the processes reported: `{"event": "world", "what": ...}` for each
  event the world saw (`robot_lost`, `graph_disconnected`, `robot_rejoined`), then
  `{"event": "messages", "links": [...]}` and `{"event": "processes", "exit_codes": {...}}`;
* an experiment adds `{"event": "check", "properties": [...]}` (orchestrator/experiments/checker.py reads
  the lines above).

Why appended, not written whole like the other result files: the history is a log of events
in wall-clock order, and a run that crashes or is killed must keep what it did up to then.
Each line goes to the file in one `write` on a descriptor opened with O_APPEND, so a line is
either in the file whole or, after a crash in the middle of that very write, cut short at the
end; `read_history` leaves such a last line out.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from protocol.rules.steps import step_of
from protocol.scenario.spec import Scenario

HISTORY_FILE = "history.jsonl"

Entry = dict[str, Any]


class HistoryLog:
    """Appends entries to a history file, each line in one write, as soon as it is given. A
    failed write (a full disk) is kept in `error` and stops the log; the run goes on and says
    at its end that the history was not saved whole."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.error: OSError | None = None
        self._fd: int | None = None

    def append(self, entry: Entry) -> None:
        if self.error is not None:
            return
        data = (json.dumps(entry) + "\n").encode()
        try:
            if self._fd is None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            written = os.write(self._fd, data)
            while written < len(data):      # only on a nearly full disk; the rest follows
                written += os.write(self._fd, data[written:])
        except OSError as err:
            if err.filename is None:
                err.filename = str(self.path)
            self.error = err

    def extend(self, entries: list[Entry]) -> None:
        for entry in entries:
            self.append(entry)

    def close(self) -> None:
        """Flush to disk and close (the run folder is then moved into place)."""
        if self._fd is None:
            return
        try:
            os.fsync(self._fd)
        except OSError as err:
            self.error = self.error or err
        finally:
            os.close(self._fd)
            self._fd = None


def parse_history(text: str) -> list[Entry]:
    """The entries of a history file's text; a last line without its newline (a write cut
    short by a crash) is left out."""
    lines = text.split("\n")
    return [json.loads(line) for line in lines[:-1] if line]


def read_history(path: str | Path) -> list[Entry]:
    return parse_history(Path(path).read_text())


def fault_lines(s: Scenario) -> list[Entry]:
    """The scenario's network faults as history entries (`stop` None: to the end)."""
    return [{"event": "fault", "model": f.model, "params": dict(f.params),
             "kinds": list(f.kinds), "senders": list(f.senders),
             "receivers": list(f.receivers), "start": f.start,
             "stop": None if f.stop == float("inf") else f.stop} for f in s.faults]


def end_lines(stats: dict[str, Any]) -> list[Entry]:
    """What a fleet run's processes reported at its end, as history entries: the world's
    events (each with `what`), the message counts per link and the exit codes."""
    world = stats.get("processes", {}).get("world", {})
    lines: list[Entry] = [{"event": "world", "what": seen["event"],
                           **{k: v for k, v in seen.items() if k != "event"}}
                          for seen in world.get("events", [])]
    lines.append({"event": "messages", "links": stats.get("links", [])})
    lines.append({"event": "processes",
                  "exit_codes": stats.get("orchestrator", {}).get("exit_codes", {})})
    return lines


NETWORK_FAULT = "network_fault"
"""The nemesis action of a network fault's window (`network_fault_ops`)."""


def window_edge(what: Entry, f: str, at: float, step: int, **extra: Any) -> list[Entry]:
    """One edge of a network fault's window (`f`: start or end) as an operation: its invoke
    and its ok, at once (the receivers' fault layers apply the schedule: nothing can fail)."""
    done = {"start": "the receivers' fault layers apply it from this step",
            "end": "the receivers' fault layers stop applying it at this step"}[f]
    edge = {**what, "f": f, "at": at, "step": step, **extra}
    return [{**edge, "type": "invoke"}, {**edge, "type": "ok", "result": done}]


def network_fault_ops(s: Scenario) -> list[tuple[int, Entry]]:
    """Each network fault's window as operations, with the step each happens at: the invoke
    and ok of its start and, for a window that closes before the run ends, of its end."""
    ops: list[tuple[int, Entry]] = []
    for i, f in enumerate(s.faults):
        what = {"event": "nemesis", "action": NETWORK_FAULT, "fault": i, "model": f.model,
                "params": dict(f.params), "kinds": list(f.kinds), "senders": list(f.senders),
                "receivers": list(f.receivers)}
        start = step_of(f.start, s.dt)
        ops += [(start, e) for e in window_edge(what, "start", f.start, start)]
        if f.stop != float("inf") and step_of(f.stop, s.dt) < s.steps:
            stop = step_of(f.stop, s.dt)
            ops += [(stop, e) for e in window_edge(what, "end", f.stop, stop)]
    return sorted(ops, key=lambda op: op[0])      # stable: each invoke before its ok


class NetworkFaultTimeline:
    """Writes the network faults' operations to the history as the run reaches their steps."""

    def __init__(self, s: Scenario, append: Callable[[Entry], None],
                 clock: Callable[[], float | None] = time.time) -> None:
        self.scenario = s
        self.append = append
        self.clock = clock
        self.pending = network_fault_ops(s)
        self.open: dict[int, Entry] = {}

    def reached(self, steps_done: int) -> None:
        """The run has done `steps_done` steps: every operation due by then happens."""
        while self.pending and self.pending[0][0] <= steps_done:
            _, entry = self.pending.pop(0)
            if entry["type"] == "ok" and entry["f"] == "start":
                self.open[entry["fault"]] = entry
            elif entry["type"] == "ok":
                self.open.pop(entry["fault"], None)
            self.append({**entry, "wall": self.clock()})

    def ended(self, steps_done: int) -> None:
        """The run ended after `steps_done` steps: the windows still open close there."""
        self.reached(steps_done)
        for i, entry in sorted(self.open.items()):
            what = {k: v for k, v in entry.items()
                    if k not in ("type", "f", "at", "step", "result", "wall")}
            for edge in window_edge(what, "end", steps_done * self.scenario.dt, steps_done,
                                    reason="the run ended"):
                self.append({**edge, "wall": self.clock()})
        self.open.clear()
        self.pending.clear()


def in_process_history(s: Scenario, process_ops: list[Entry]) -> list[Entry]:
    """The history of an in-process run (`fleet sim`): the plan, then every operation, network
    and process alike, in step order (the engine carries each out at its step; no wall time)."""
    lines: list[Entry] = []
    timeline = NetworkFaultTimeline(s, lines.append, clock=lambda: None)
    for op in sorted(process_ops, key=lambda e: e["step"]):
        timeline.reached(op["step"])      # the windows due by this step first
        lines.append(op)
    timeline.ended(s.steps)
    return fault_lines(s) + lines
