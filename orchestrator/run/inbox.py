"""What the orchestrator hears during a run, and each wait of the run loop built on it.

Every wait polls the orchestrator's session through `take`: a liveliness change is noted
whichever wait it arrives in (a host's loss above all), statistics are kept for the end.
Progress reports and nemesis requests are taken only if they can be the world's (decoded and
tagged with the run key, from the world while its token is up); each report is taken once.
"""

from __future__ import annotations

import json
import os
import sys
import time
from typing import Any

from orchestrator.hosts.client import HostError
from orchestrator.run.history import NetworkFaultTimeline
from orchestrator.run.hold import RELEASE, HoldSwitch
from orchestrator.run.nemesis import Nemesis
from orchestrator.run.outcome import FleetError, describe_failure
from orchestrator.run.processes import ProcessHandle, describe_exit
from orchestrator.run.progress import ProgressLine
from orchestrator.run.stats import link_table
from orchestrator.run.topology import Topology
from orchestrator.run.world_watch import WorldWatch
from protocol.scenario.spec import Scenario
from protocol.session.transport import DEFAULT_LEASE_MS, LivelinessChange, Sample, Transport
from protocol.wire import keys
from protocol.wire.messages import Control, NemesisOp, Progress, Stats


def not_ready(needed: set[str], ready: set[str], alive: set[str]) -> set[str]:
    """Of the processes `needed`, those whose ready token has not come, and the world if its
    alive token has not (the world's reports and requests count only while it is up)."""
    world_unseen = keys.WORLD in needed and keys.WORLD not in alive
    return (needed - ready) | ({keys.WORLD} if world_unseen else set())


class RunInbox:
    """The orchestrator's session during one run, and what it has learnt from it."""

    def __init__(self, s: Scenario, run: str, transport: Transport, topology: Topology,
                 processes: dict[str, ProcessHandle], gone: set[str], nemesis: Nemesis,
                 hold: HoldSwitch | None, realtime: bool,
                 timeline: NetworkFaultTimeline) -> None:
        """`timeline`: the network faults' operations, written to the history as the world's
        progress reaches their steps."""
        self.scenario = s
        self.timeline = timeline
        self.run = run
        self.transport = transport
        self.topology = topology
        self.processes = processes
        self.gone = gone                              # robots the run goes on without
        self.nemesis = nemesis
        self.hold = hold
        self.realtime = realtime
        self.alive: set[str] = set()                  # processes whose `alive` token is up
        self.world = WorldWatch(lambda: processes.get(keys.WORLD))
        self.stats_samples: list[Sample] = []
        self.progress_seq = 0                         # the world's last progress report taken
        self.started = False                          # the start was sent
        self.held_at: int | None = None               # the world said it holds before it
        self.holding = False
        """A hold was sent or reported by the world and not released since (a SIGUSR1 then
        releases the run)."""

    # --- every wait -----------------------------------------------------------------------------

    def take(self, item: Any) -> Any:
        """What every wait does with what it polled; the item is returned for its own use."""
        if isinstance(item, LivelinessChange):
            self._note_alive(item)
        elif isinstance(item, Sample) and item.tag == "stats":
            self.stats_samples.append(item)
        return item

    def poll(self, timeout: float) -> Any:
        return self.take(self.transport.poll(timeout))

    def _note_alive(self, item: LivelinessChange) -> None:
        if item.key.startswith("fleet/hosts/"):
            if not item.alive:
                self._note_host_lost(keys.last_chunk(item.key))
        elif "/alive/" in item.key:
            name = keys.last_chunk(item.key)
            (self.alive.add if item.alive else self.alive.discard)(name)
            if name == keys.WORLD:
                self.world.token(item.alive)

    def _note_host_lost(self, name: str) -> None:
        """A host's daemon token went: the host and everything on it are gone (its processes
        then read as killed, and the run follows on_robot_loss)."""
        went = self.topology.lose_host(name, set(self.processes))
        if went is not None:
            print(f"fleet run: host {name} was lost; with it: {', '.join(went) or 'nothing'}",
                  file=sys.stderr, flush=True)

    # --- the world's reports --------------------------------------------------------------------

    def progress(self, item: Sample) -> Progress | None:
        """A progress report, if it can be the world's: decoded and tagged with the run key,
        from the world while its token is up, with a known status and a step of this run."""
        msg = self.transport.decode(item, Progress, keys.WORLD)
        if msg is None:
            return None
        if keys.WORLD not in self.alive:
            reason: str | None = "sender_absent"
        elif msg.seq <= self.progress_seq:      # a report put again: each is taken once
            reason = "duplicate"
        elif msg.status not in ("running", "done", "error"):
            reason = "unexpected"
        elif not 0 <= msg.step <= self.scenario.steps or msg.steps != self.scenario.steps:
            reason = "out_of_range"
        else:
            reason = None
        if reason is not None:
            self.transport.reject(item.key, reason)
            return None
        self.progress_seq = msg.seq
        return msg

    def nemesis_request(self, item: Sample) -> None:
        """A request to the nemesis, if it can be the world's: carried out by the nemesis,
        which obeys only the scenario's schedule, or refused (counted by reason, and listed)."""
        request = self.transport.decode(item, NemesisOp, keys.WORLD)
        if request is None:
            return
        if keys.WORLD not in self.alive:
            self.transport.reject(item.key, "sender_absent")
            return
        if not self.started:
            self.nemesis.refuse(request, "before_start")
            self.transport.reject(item.key, "before_start")
            return
        done = self.nemesis.request(request)
        if isinstance(done, str):
            self.transport.reject(item.key, done)

    def world_error(self, wait_s: float = 0.5) -> str | None:
        """What the world said went wrong, if it says so within `wait_s`."""
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            item = self.poll(0.05)
            if isinstance(item, Sample) and item.tag == "progress":
                msg = self.transport.decode(item, Progress, keys.WORLD)
                if isinstance(msg, Progress) and msg.status == "error":
                    return msg.detail
        return None

    # --- the processes --------------------------------------------------------------------------

    def dead_process(self) -> str | None:
        """The first process that exited and ends the run, said as the error will say it (a
        robot the run goes on without is handed to the nemesis instead); a world that stopped
        answering first (its robots leave because of it)."""
        if (silent := self.world.silence()) is not None or self.world.settling():
            return silent
        for name, p in self.processes.items():
            if name in self.gone:
                continue
            code = p.poll()
            if code is not None and name in self.scenario.robot_ids and \
                    self.scenario.on_robot_loss.action == "continue":
                self.gone.add(name)
                self.nemesis.exited(name, code)
                continue
            if code is not None:
                what = {keys.WORLD: "the world", keys.DASHBOARD: "the dashboard"}.get(
                    name, f"robot {name}")
                host = getattr(p, "host", None)
                if host is not None and host.lost:
                    went = next((h["processes"] for h in self.topology.hosts_lost
                                 if h["host"] == host.name), [])
                    return (f"host {host.name} was lost; with it: {', '.join(went)} (its "
                            f"daemon's liveliness token went, and {what} with it)")
                return f"{what} (pid {p.pid}) {describe_exit(code)}; see logs/{name}.log"
        return None

    def with_hosts_lost(self, failure: BaseException) -> BaseException:
        """What ended a run across hosts, led by the news of a host lost: the first process to
        notice (the world, a robot waiting for a neighbour, this process) may have seen only
        its own part of it. An interrupt is left as it is."""
        if isinstance(failure, KeyboardInterrupt) or not self.topology.remote_hosts:
            return failure
        try:
            self._wait_host_news()
        except KeyboardInterrupt as err:
            return err
        news = "; ".join(f"host {h['host']} was lost; with it: {', '.join(h['processes'])}"
                         for h in self.topology.hosts_lost)
        if not news or str(failure).startswith(news.split(";", 1)[0]):
            return failure
        if not isinstance(failure, (FleetError, HostError, OSError)):
            failure.add_note(f"fleet run: meanwhile {news}")   # a bug keeps its traceback
            return failure
        error = FleetError(f"{news} ({describe_failure(failure)})")
        error.__cause__ = failure
        return error

    def _wait_host_news(self, wait_s: float = 0.5) -> None:
        """Give the news of a host lost (its daemon's token went) a moment to arrive: up to a
        lease and a half while no host is known to be lost (the world may have stopped the run
        on a robot of a killed host before this process's links to that host lapsed)."""
        began = time.monotonic()
        longest = began + 1.5 * DEFAULT_LEASE_MS / 1000
        while (now := time.monotonic()) < longest and (
                now < began + wait_s or not self.topology.hosts_lost):
            self.poll(0.05)

    # --- the waits of the run loop --------------------------------------------------------------

    def wait_ready(self, needed: set[str], timeout: float) -> None:
        """Until every process in `needed` has declared its ready token, and the world's
        `alive` token is seen too: its reports and requests count only while it is, and the
        two kinds of token come through two subscriptions, in either order."""
        ready: set[str] = set()
        deadline = time.monotonic() + timeout
        waiting = ""          # what the world said it waits for (robots' bodies over ROS 2)
        while missing := not_ready(needed, ready, self.alive):
            if (dead := self.dead_process()) is not None:
                raise FleetError(f"before the start: {dead}")
            if time.monotonic() > deadline:
                said = f" (the world waits: {waiting})" if waiting and keys.WORLD not in ready \
                    else ""
                raise FleetError(f"the fleet was not ready after {timeout:.0f} s; "
                                 f"not connected: {', '.join(sorted(missing))}{said}")
            item = self.transport.poll(0.05)
            if isinstance(item, LivelinessChange) and "/ready/" in item.key:
                (ready.add if item.alive else ready.discard)(keys.last_chunk(item.key))
            elif isinstance(self.take(item), LivelinessChange):
                pass
            elif isinstance(item, Sample) and item.tag == "progress":
                report = self.progress(item)     # nothing is due yet but what it waits for
                if report is not None and report.step == 0 and report.detail:
                    waiting = report.detail
            elif isinstance(item, Sample) and item.tag == "nemesis":
                self.nemesis_request(item)       # nothing is due yet: refused

    def wait_released(self) -> None:
        """Every process ready, before the start: until a SIGUSR1 (a process that dies
        meanwhile ends the run, as before the start)."""
        print(f"fleet run: every process is ready; held before the start; "
              f"`kill -USR1 {os.getpid()}` starts it", file=sys.stderr, flush=True)
        assert self.hold is not None
        while not self.hold.take(most=1):           # any request starts it; later ones wait
            if (dead := self.dead_process()) is not None:
                raise FleetError(f"before the start: {dead}")
            self.poll(0.05)
        print("fleet run: released; starting", file=sys.stderr, flush=True)

    def watch(self, control: Any, show_progress: bool) -> Progress:
        """Until the world reports done or error; a dead process ends the run with an error
        that names it (and the world's account of what it saw, if it sent one)."""
        progress = ProgressLine(self.scenario.steps, show_progress)
        try:
            while True:
                item = self.poll(0.1)
                if self.hold is not None:
                    self._pass_on_holds(control, progress)
                if isinstance(item, Sample) and item.tag == "progress":
                    msg = self.progress(item)
                    if msg is not None:
                        self._note_hold(msg, progress)
                        self.timeline.reached(msg.step)
                        progress.show(msg.step)
                        if msg.status != "running":
                            self.world.ended = True
                            return msg
                elif isinstance(item, Sample) and item.tag == "nemesis":
                    self.nemesis_request(item)
                elif item is None and (dead := self.dead_process()) is not None:
                    world_said = self.world_error()
                    raise FleetError(dead + (f" (the world: {world_said})" if world_said else ""))
        finally:
            progress.end()

    def _pass_on_holds(self, control: Any, progress: ProgressLine) -> None:
        """The SIGUSR1s since the last turn, as holds and releases to the world."""
        assert self.hold is not None
        for request in self.hold.take():
            if self.realtime:
                progress.note("fleet run: SIGUSR1 ignored: a realtime run follows the wall "
                              "clock; it cannot be held", always=True)
                continue
            command = "release" if request == RELEASE or self.holding else "hold"
            self.holding = command == "hold"
            control.put(Control(keys.ORCHESTRATOR, control.next_seq(), time.time(), command, -1))

    def _note_hold(self, msg: Progress, progress: ProgressLine) -> None:
        """Say when the world holds the run and when it lets it go."""
        if msg.detail == "held" and self.held_at is None:
            self.held_at = msg.step
            self.holding = True
            progress.note(f"fleet run: held before step {msg.step}; "
                          f"`kill -USR1 {os.getpid()}` releases it", always=True)
        elif msg.detail == "released" and self.held_at is not None:
            self.held_at = None
            self.holding = False
            progress.note(f"fleet run: released at step {msg.step}", always=True)

    def collect_stats(self, needed: set[str], timeout: float = 2.0) -> dict[str, Any]:
        """The statistics every process in `needed` sends as it stops, for up to `timeout`."""
        processes: dict[str, Any] = {}
        deadline = time.monotonic() + timeout
        transport = self.transport
        while not needed <= set(processes) and time.monotonic() < deadline:
            item = self.stats_samples.pop() if self.stats_samples else transport.poll(0.05)
            if isinstance(item, LivelinessChange):
                self._note_alive(item)          # a host lost at the end is news too
            elif isinstance(item, Sample) and item.tag == "stats":
                sender = keys.last_chunk(item.key)
                if sender not in needed | {keys.DASHBOARD}:
                    transport.count_received(item.key)
                    transport.reject(item.key, "unknown_sender")
                    continue
                body = self._stats_body(item, sender)
                if body is not None:
                    processes[sender] = body
        own = transport.counters()        # what the orchestrator itself took and refused
        return {"run": self.run, "processes": processes, "orchestrator_messages": own,
                "missing": sorted(needed - set(processes)),
                "links": link_table({**processes, keys.ORCHESTRATOR: own})}

    def _stats_body(self, item: Sample, sender: str) -> dict[str, Any] | None:
        msg = self.transport.decode(item, Stats, sender)
        if not isinstance(msg, Stats):
            return None
        try:
            body = json.loads(msg.body)
        except ValueError:
            body = None
        if isinstance(body, dict):
            return body
        self.transport.reject(item.key, "malformed")
        return None
