"""What the world's step feeds once it is done: the outputs, behind one small interface.

After each step the world hands every sink the same `StepDone` (`World.loop`): the journal
appends the steps done to its file now and then, the dashboard's frames go out (never holding
the run back), the ROS 2 live view publishes (`--ros2-publish`: `ros2.live_view.LiveView` is a
sink as it is), and the orchestrator hears the progress. None of them changes the run; which
are there is decided once, when the world is made.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from model.trajectory import Trajectory
from protocol.journal import JournalWriter
from world.reports import Reports


@dataclass(frozen=True)
class StepDone:
    """Step k, as a sink sees it after the bodies moved."""

    k: int
    pose: np.ndarray
    """[N,3] the poses step k led to (the start of step k + 1)"""
    trajectory: Trajectory
    """Rows 0..k recorded (`trajectory.rows` is k + 1)"""
    lost: list[str]
    """The robots counted out of step k, in the scenario's order"""


class Sink(Protocol):
    def step(self, done: StepDone) -> None: ...


class JournalSink:
    """The steps done, appended in chunks to the journal (`protocol.journal`)."""

    def __init__(self, journal: JournalWriter) -> None:
        self.journal = journal

    def step(self, done: StepDone) -> None:
        self.journal.maybe_append(done.trajectory)


class FrameSink:
    """One `world/frame` message a step, for the dashboard."""

    def __init__(self, reports: Reports) -> None:
        self.reports = reports

    def step(self, done: StepDone) -> None:
        self.reports.frame(done.k, done.trajectory, done.lost)


class ProgressSink:
    """The steps done so far, to the orchestrator (at most every `PROGRESS_EVERY_S`)."""

    def __init__(self, reports: Reports) -> None:
        self.reports = reports

    def step(self, done: StepDone) -> None:
        self.reports.progress(done.k + 1)


