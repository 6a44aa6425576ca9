"""What the world tells the others about the run: progress to the orchestrator, frames to a
dashboard (never holding the run back), and its statistics at the end."""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np

from protocol.scenario.spec import Scenario
from protocol.session.transport import Transport
from protocol.wire import keys
from protocol.wire.messages import Command, Frame, Progress
from model.trajectory import Trajectory

PROGRESS_EVERY_S = 0.25
"""At most this often a progress report while running (a hold, a release and the end always)."""


class Reports:
    def __init__(self, s: Scenario, run: str, transport: Transport, blocking: bool,
                 frames: bool) -> None:
        self.scenario = s
        self.transport = transport
        index = {rid: i for i, rid in enumerate(s.robot_ids)}
        self.progress_pub = transport.publisher(keys.progress(run), blocking)
        # frames for a dashboard; it must never hold the run back, so they are dropped if the
        # link is congested
        self.frame_pub = transport.publisher(keys.frame(run), block=False) if frames else None
        self.latest_links: list[Command | None] = [None] * len(s.robots)
        """Each robot's latest command: its report on its links (age, staleness)."""
        self.command_times: list[deque[float]] = [deque() for _ in s.robots]
        self.edge_slots = [(index[e.a], index[e.b],
                            [nid for nid, _ in s.neighbours(e.a)].index(e.b),
                            [nid for nid, _ in s.neighbours(e.b)].index(e.a)) for e in s.edges]
        self.last_progress = 0.0

    def progress(self, step: int, status: str = "running", detail: str = "",
                 force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self.last_progress > PROGRESS_EVERY_S:
            self.last_progress = now
            self.progress_pub.put(Progress(keys.WORLD, self.progress_pub.next_seq(), self.transport.now(),
                                           step, self.scenario.steps, status, detail))

    def command_came(self, i: int) -> None:
        """A command of robot i arrived (the dashboard's command rate)."""
        if self.frame_pub is not None:
            self.command_times[i].append(time.monotonic())

    def frame(self, k: int, rec: Trajectory, lost: list[str]) -> None:
        """Step k as the dashboard shows it, with every edge's link health."""
        if self.frame_pub is None:
            return
        ages, stale = [], []
        for a, b, slot_ab, slot_ba in self.edge_slots:   # the worse of both directions
            ca, cb = self.latest_links[a], self.latest_links[b]
            ages.append(max(_link(ca, "link_age_ms", slot_ab), _link(cb, "link_age_ms", slot_ba)))
            stale.append(max(_link(ca, "link_stale", slot_ab), _link(cb, "link_stale", slot_ba)))
        now = time.monotonic()
        rates = []
        for arrivals in self.command_times:
            while arrivals and arrivals[0] < now - 1.0:
                arrivals.popleft()
            rates.append(float(len(arrivals)))
        self.frame_pub.put(Frame(keys.WORLD, self.frame_pub.next_seq(), self.transport.now(), k,
                                 k * self.scenario.dt, rec.pose[k].ravel().tolist(),
                                 rec.alpha_v[k].ravel().tolist(), rec.cmd[k].ravel().tolist(),
                                 rec.h[k].tolist(), rec.clearance[k].tolist(),
                                 (float(rec.reference[k, 0]), float(rec.reference[k, 1])),
                                 ages, stale, rates, lost))


def _link(c: Command | None, name: str, slot: int) -> float:
    """A robot's report on its link to a neighbour slot (0 before its first command)."""
    values = getattr(c, name) if c is not None else []
    return values[slot] if slot < len(values) else 0.0


def age_percentiles_ms(ages: list[float]) -> dict[str, Any]:
    values = np.array(ages) if ages else np.zeros(1)
    return {"p50": float(np.percentile(values, 50) * 1e3),
            "p99": float(np.percentile(values, 99) * 1e3)}
