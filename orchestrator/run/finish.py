"""The end of a fleet run, however it ended: what the processes saved read back (the world's
trajectory, or its journal if it died), stats.json, metrics.json of the steps done,
status.json, the history completed, the caller's outputs added to a completed run, and the
results put in place; an unfinished run raises what ended it, saying what was saved where."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from engine.metrics import compute_metrics, load_kernels
from orchestrator.outputs.results import (OutputError, RunFolder, output_error,
                                          read_trajectory, write_json, write_status)
from orchestrator.run.history import HistoryLog, NetworkFaultTimeline, end_lines
from orchestrator.run.outcome import FleetError, FleetInterrupted, FleetResult, describe_failure
from orchestrator.run.stats import realtime_summary
from protocol.atomic_files import remove_leftover_writes
from protocol.journal import recover_trajectory
from protocol.scenario.spec import Scenario
from protocol.shell import usable_cores
from protocol.wire import keys


@dataclass
class RunEnd:
    """What the end of a run writes with, and what it found."""

    scenario: Scenario
    run: str
    folder: RunFolder
    history: HistoryLog
    timeline: NetworkFaultTimeline
    realtime: bool
    hosts_lost: list[dict[str, Any]] | None
    """Across hosts: the hosts lost (status.json says them, none too); None on one machine."""
    extra_outputs: Callable[[Path, FleetResult], None] | None

    @property
    def out(self) -> Path:
        return self.folder.work

    def prepare(self) -> None:
        """Load what `finish` computes with, on a thread, while the run starts and goes: a
        stopped run's results then follow its stop at once (an interrupted one within its 2 s,
        on a loaded machine too). Beside a realtime run only if they are cached: else the load
        compiles them, seconds of a core that the run's robots would miss periods for. A
        failure here is the same failure in `finish`, which reports it."""
        only_if_cached = self.realtime

        def load() -> None:
            try:
                load_kernels(self.scenario, only_if_cached)
            except Exception:   # noqa: BLE001: `finish` meets and reports it
                pass
        threading.Thread(target=load, name="load-metrics-kernels", daemon=True).start()

    def finish(self, stats: dict[str, Any], startup_s: float, run_s: float,
               failure: BaseException | None) -> FleetResult:
        """Every process has stopped: write the results and put them in place, or raise."""
        # one killed mid-write (after the stop's grace) left a temporary file
        remove_leftover_writes(self.out)
        problems: list[OutputError] = []
        arrays, recovered, missing = self._saved_trajectory(problems)
        reasons = [describe_failure(failure)] if failure is not None else []
        reasons += missing
        metrics = {} if arrays is None else self._metrics(arrays, stats, startup_s, run_s)
        steps_done = 0 if arrays is None else int(arrays["t"].shape[0])
        self.timeline.ended(steps_done)          # the windows still open close here
        self._write(stats, metrics if arrays is not None else None, problems)
        result = FleetResult(self.out, metrics, stats, startup_s, run_s)
        status = "completed" if failure is None else (
            "interrupted" if isinstance(failure, KeyboardInterrupt) else "failed")
        if status == "completed" and steps_done != self.scenario.steps:
            status = "failed"
            reasons = [f"the trajectory has {steps_done} of {self.scenario.steps} steps"]
        if status == "completed" and not problems and self.extra_outputs is not None:
            try:
                self.extra_outputs(self.out, result)
            except OSError as err:
                problems.append(output_error(err, self.out))
            except KeyboardInterrupt as err:    # the run is whole; what was being added is not
                failure, status = err, "interrupted"
                reasons = [f"{describe_failure(err)} while writing the run's outputs"]
        if problems and status == "completed":
            status, reasons = "failed", [str(problems[0])]
        reason = "; ".join(reasons)
        self._write_status(status, steps_done, reason, metrics, recovered, problems)
        result.out = where = self.folder.commit(complete=status == "completed")
        if status == "completed":
            return result
        saved = (f"saved {steps_done} of {self.scenario.steps} steps ({status}) in "
                 f"{self.folder.describe(where)}")
        if problems:
            saved += "; not saved: " + ", ".join(p.path.name for p in problems)
        raise _ending(failure, reason, saved)

    def _saved_trajectory(self, problems: list[OutputError]
                          ) -> tuple[dict[str, np.ndarray] | None, int | None, list[str]]:
        """The world's trajectory (recovered from its journal if it died without saving it),
        how many steps were recovered, and what to say of a missing one."""
        said = []
        try:
            recovered = recover_trajectory(self.out, list(self.scenario.robot_ids), self.scenario.dt)
        except OSError as err:
            recovered = None
            problems.append(output_error(err, self.out / "trajectory.npz"))
        if recovered is not None:
            said.append(f"the world ended without saving its trajectory: {recovered} steps "
                        f"recovered from its journal")
        arrays = None
        try:
            arrays = read_trajectory(self.out)
        except FileNotFoundError:
            said.append("the world saved no trajectory")
        except Exception as err:    # never with an atomic write; say so if it happens
            said.append(f"trajectory.npz unreadable: {err}")
        return arrays, recovered, said

    def _metrics(self, arrays: dict[str, np.ndarray], stats: dict[str, Any], startup_s: float,
                 run_s: float) -> dict[str, Any]:
        world_wall = stats["processes"].get(keys.WORLD, {}).get("wall_s") or run_s
        metrics = compute_metrics(self.scenario, arrays, world_wall)
        metrics["engine"] = "fleet-realtime" if self.realtime else "fleet-lockstep"
        metrics["startup_s"] = startup_s
        if self.realtime:       # cores: only when every process ran on this machine
            metrics.update(realtime_summary(
                stats, self.scenario, None if self.hosts_lost is not None else usable_cores()))
        return metrics

    def _write(self, stats: dict[str, Any], metrics: dict[str, Any] | None,
               problems: list[OutputError]) -> None:
        """stats.json, metrics.json (if there is a trajectory) and the history's end."""
        for name, body in (("stats.json", stats), ("metrics.json", metrics)):
            if body is None:
                continue
            try:
                write_json(self.out / name, body)
            except OSError as err:
                problems.append(output_error(err, self.out / name))
        # what the processes reported, after what happened live; then the file is complete
        self.history.extend(end_lines(stats))
        self.history.close()
        if self.history.error is not None:
            problems.append(output_error(self.history.error, self.history.path))

    def _write_status(self, status: str, steps_done: int, reason: str, metrics: dict[str, Any],
                      recovered: int | None, problems: list[OutputError]) -> None:
        extra: dict[str, Any] = {}
        if self.hosts_lost is not None:
            extra["hosts_lost"] = [{"host": h["host"], "processes": h["processes"]}
                                   for h in self.hosts_lost]
        if recovered is not None:
            extra["recovered_from_journal"] = recovered
        try:
            write_status(self.out, status, steps_done, self.scenario.steps, reason,
                         engine=metrics.get("engine"), run=self.run, **extra)
        except OSError as err:
            problems.append(output_error(err, self.out / "status.json"))


def _ending(failure: BaseException | None, reason: str, saved: str) -> BaseException:
    """What an unfinished run raises: FleetInterrupted, a FleetError, or a bug's own exception
    (its traceback kept) with a note of what was saved."""
    if isinstance(failure, KeyboardInterrupt):
        interrupted = FleetInterrupted(str(failure), saved)
        interrupted.__cause__ = failure
        return interrupted
    if failure is None or isinstance(failure, (FleetError, OSError)):
        error = FleetError(reason)
        error.saved = saved
        error.__cause__ = failure
        return error
    failure.add_note(f"fleet run: {saved}")
    return failure
