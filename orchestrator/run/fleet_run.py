"""`fleet run`: the scenario as a fleet of processes over Zenoh.

The run loop, read top to bottom in `FleetRun.execute`: the topology checks what it needs
(`topology.py`); the run folder is opened and the resolved scenario written into it; the
topology prepares (routers) and opens the orchestrator's session; every process is spawned on
its host, waited for until connected to everyone it talks to (their `ready` tokens), started,
watched (`inbox.py`: progress, the nemesis' requests, processes and hosts lost), stopped; then
`finish.py` writes the results: `trajectory.npz` (by the world), `metrics.json`, `logs/`,
`stats.json`, `pids.json`, `status.json` and the live `history.jsonl`.

Results are never lost or corrupt: every file is written whole or not at all; a run into a
folder that holds a previous run works beside it and replaces it only when complete. An
interrupted (SIGINT, SIGTERM) or failed run still stops every process, saves the steps done
(the world writes its trajectory on any end), the statistics the processes sent, metrics of
those steps and its status, and says where. A second interrupt kills every process at once.
"""

from __future__ import annotations

import os
import re
import secrets
import signal
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from orchestrator.outputs.results import (RunFolder, estimated_trajectory_bytes, output_error,
                                          write_json, write_scenario)
from orchestrator.run.finish import RunEnd
from orchestrator.run.history import (HISTORY_FILE, HistoryLog, NetworkFaultTimeline,
                                      fault_lines)
from orchestrator.run.inbox import RunInbox
from orchestrator.run.nemesis import RunProcesses, Nemesis
from orchestrator.run.outcome import FleetError, FleetOptions, FleetResult
from orchestrator.run.processes import LocalHost, ProcessHandle, exits_note, stop_all
from orchestrator.run.process_spec import ProcessSpec
from orchestrator.run.ros2_stop import NoStop, RobotStopper, stopper_for
from orchestrator.run.topology import Topology, topology_for
from model.law import load_law
from protocol.atomic_files import remove_leftover_writes
from protocol.scenario.spec import Scenario
from protocol.session.params import answer_params
from protocol.session.transport import Transport
from protocol.shell import busy_fraction, machine_cpu_times, usable_cores
from protocol.wire import keys
from protocol.wire.messages import Control, new_run_key

EXIT_GRACE_S = 5.0
"""After the stop, how long the processes get to exit by themselves (they normally take well
under a second; a loaded machine can take longer) before SIGTERM."""
SALVAGE_GRACE_S = 1.5
"""After an interrupt or a failure, how long the processes get to act on the stop (the world
saves its trajectory, everyone sends statistics) and exit before SIGTERM (on which the world
still saves its trajectory) and, 0.5 s later, SIGKILL."""


def run_id_for(name: str) -> str:
    slug = re.sub(r"[^a-z0-9_-]+", "-", name.lower()).strip("-")[:40] or "run"
    return f"{slug}-{secrets.token_hex(3)}"


@dataclass
class _Run:
    """How far a run got: its timings, the statistics collected at its stop and what ended it
    otherwise."""

    startup_s: float = 0.0
    run_s: float = 0.0
    stats: dict[str, Any] | None = None
    failure: BaseException | None = None


class FleetRun:
    """One run of the fleet; `execute` returns only when every process it started is gone."""

    def __init__(self, s: Scenario, out: Path, options: FleetOptions) -> None:
        self.scenario = s
        self.options = options
        self.out = Path(out)       # the folder asked for; once open, the one the run writes in
        self.run = run_id_for(s.name)
        self.key = new_run_key()
        """The run's key: made here, handed to each child through its standard input."""
        self.start_timeout = options.start_timeout or 30.0 + 0.2 * len(s.robots)
        self.topology: Topology = topology_for(
            s, self.run, options.host or LocalHost(), options.hosts, options.listen,
            tuple(options.connect), options.zenoh_config,
            Path(options.certs) if options.certs is not None else None,
            options.dashboard is not None)
        self.pids: dict[str, int] = {}
        self.processes: dict[str, ProcessHandle] = {}
        self.specs: dict[str, ProcessSpec] = {}
        self.gone: set[str] = set()                   # robots the run goes on without
        self.stopper: RobotStopper | NoStop = NoStop()    # the robots' second stopper
        self.machine_busy: float | None = None
        """The share of this machine's cores busy while the run ran, whoever used them (None
        where it cannot be read, or the run may not use every core)."""
        self.history = HistoryLog(self.out / HISTORY_FILE)   # opened in the run folder
        self.timeline = NetworkFaultTimeline(s, self.history.append)
        self.nemesis = Nemesis(s, RunProcesses(self.processes, self.gone, self.topology.host_of,
                                        self.specs, self.out / "logs", self.key,
                                        self._record_pid), self.history.append)

    def execute(self) -> FleetResult:
        """Run, stop every process, write the results and put them in place. Raises OutputError
        (before_run) for an output folder that cannot be used, FleetError when the run failed
        and FleetInterrupted on SIGINT/SIGTERM, each after saving what it could."""
        self.topology.check()           # before anything starts, even the run folder
        folder = RunFolder.open(self.out, estimated_trajectory_bytes(self.scenario))
        self.out = folder.work
        # the history is written live, into the folder the run works in (the staging folder
        # when a previous run is there): what the nemesis does is on disk as it happens
        self.history.path = self.out / HISTORY_FILE
        self.nemesis.fleet.logs = self.out / "logs"
        try:
            scenario_path = write_scenario(self.out, self.scenario)   # what every process reads
        except OSError as err:
            raise output_error(err, self.out, before_run=True) from err
        launched = time.monotonic()
        end = RunEnd(self.scenario, self.run, folder, self.history, self.timeline,
                     self.options.realtime,
                     self.topology.hosts_lost if self.topology.remote_hosts else None,
                     self.options.extra_outputs)
        end.prepare()
        try:
            self.topology.prepare(self.out, self._record_pid)
            transport = self.topology.session(self.key)
            lingering, stats, run, failure = self._in_session(transport, scenario_path,
                                                              launched)
            routers = self.topology.stop_routers(session_open=False)    # last: a local one
            if routers is not None:
                stats["routers"] = routers
            try:
                stats["orchestrator"] = self._own_stats(run)
                result = end.finish(stats, run.startup_s, run.run_s, failure)
            except BaseException:
                if lingering is not None:
                    stop_all([lingering], grace_s=0.0)
                raise
            result.dashboard = lingering
            return result
        finally:
            self.topology.teardown()

    def _in_session(self, transport: Transport, scenario_path: Path, launched: float
                    ) -> tuple[ProcessHandle | None, dict[str, Any], _Run, BaseException | None]:
        """The run on the orchestrator's session, until every process has stopped: the web
        dashboard that stays (if any), the statistics, how far the run got, what ended it."""
        self.history.extend(fault_lines(self.scenario))     # the plan first; then what happens
        with transport:
            try:
                endpoint = self.topology.endpoints(transport)
                control = self._listen(transport)
                inbox = RunInbox(self.scenario, self.run, transport, self.topology, self.processes,
                                 self.gone, self.nemesis, self.options.hold,
                                 self.options.realtime, self.timeline)
                run = self._run(inbox, control, endpoint, scenario_path, launched)
                d = self.options.dashboard
                lingering = self.processes.get(keys.DASHBOARD) if (
                    run.failure is None and d is not None and d.web) else None
                stats, failure = self._stop(inbox, control, run.failure, lingering, run.stats)
                stats["hosts"] = self.topology.collect(self.out, set(self.specs))
                routers = self.topology.stop_routers(session_open=True)
                if routers is not None:
                    stats["routers"] = routers
            except KeyboardInterrupt:     # a second one, before the stop got going
                self._kill_all()
                raise
            finally:
                try:
                    self.stopper.close()    # every end: a zero last, whoever sent the rest
                finally:
                    self.topology.release_hosts()
        return lingering, stats, run, failure

    def _listen(self, transport: Transport) -> Any:
        """The control publisher, and everything the orchestrator hears and answers."""
        control = transport.publisher(keys.control(self.run))
        transport.subscribe(keys.progress(self.run), "progress")
        transport.subscribe(keys.nemesis(self.run), "nemesis")
        answer = answer_params(self.scenario, self.run, self.key)
        if transport.exact_keys:       # the routers allow exact keys only
            for name in [keys.WORLD, *self.scenario.robot_ids, keys.DASHBOARD]:
                transport.subscribe(keys.stats(self.run, name), "stats")
                transport.watch_liveliness(keys.ready(self.run, name))
                transport.watch_liveliness(keys.alive(self.run, name))
                transport.serve(keys.params(self.run, name), answer)
        else:
            transport.subscribe(keys.all_stats(self.run), "stats")
            transport.watch_liveliness(keys.all_ready(self.run))
            transport.watch_liveliness(keys.all_alive(self.run))
            transport.serve(keys.all_params(self.run), answer)
        transport.declare_token(keys.alive(self.run, keys.ORCHESTRATOR))
        return control

    def _run(self, inbox: RunInbox, control: Any, endpoint: dict[str, str],
             scenario_path: Path, launched: float) -> _Run:
        """Spawn, wait until ready, start, watch until the world is done, stop and collect the
        statistics; what went wrong (an interrupt too) is returned, not raised."""
        run = _Run()
        run_started: float | None = None
        hold, o = self.options.hold, self.options
        try:
            self.stopper = stopper_for(self.scenario, self.run, o.bodies, o.realtime)  # first: discovery
            inbox.world.on_gone = self.stopper.stop
            self._spawn(endpoint, scenario_path)
            inbox.world.follow()
            inbox.wait_ready({keys.WORLD, *self.scenario.robot_ids} |
                             ({keys.DASHBOARD} if o.dashboard else set()), self.start_timeout)
            self.stopper.wait_matched()
            run.startup_s = time.monotonic() - launched
            if o.before_start is not None:
                o.before_start(inbox.transport, self.run)
            if hold is not None and hold.before_start:
                inbox.wait_released()
            if hold is not None and hold.at is not None:
                self._command(control, "hold", hold.at)
            self._command(control, "start")
            inbox.started = True
            run_started = time.monotonic()
            # the whole machine's share only where the run may use all of it (its affinity):
            # else other cores' work would count against it
            cpu_before = machine_cpu_times() if usable_cores() == os.cpu_count() else None
            if o.after_start is not None:
                o.after_start(inbox.transport, self.run)
            final = inbox.watch(control, o.show_progress)
            run.run_s = time.monotonic() - run_started
            self.machine_busy = busy_fraction(cpu_before, machine_cpu_times())
            self._command(control, "stop")
            run.stats = inbox.collect_stats(self._stats_needed())
            if final.status != "done":
                raise FleetError(f"the world stopped the run: {final.detail}"
                                 + exits_note(self.processes))
        except BaseException as err:       # an interrupt too: stop, save, then say so
            run.failure = inbox.with_hosts_lost(err)
            if run_started is not None and not run.run_s:
                run.run_s = time.monotonic() - run_started
        return run

    def _command(self, control: Any, command: str, step: int = -1) -> None:
        control.put(Control(keys.ORCHESTRATOR, control.next_seq(), time.time(), command, step))

    def _stats_needed(self) -> set[str]:
        return {keys.WORLD, *self.scenario.robot_ids} - self.gone

    def _spawn(self, endpoint: dict[str, str], scenario_path: Path) -> None:
        """Every process on its host, its pid in pids.json."""
        self.specs.update(self._specs(endpoint, scenario_path))
        self._record_pid("orchestrator", os.getpid())
        for name, spec in self.specs.items():
            host = self.topology.host_of(name)
            self.processes[name] = host.spawn(spec, self.out / "logs" / f"{name}.log", self.key)
            launcher = getattr(host, "launcher", None)
            if launcher is not None and "launcher" not in self.pids:
                self._record_pid("launcher", launcher.pid)    # it forks the robots
        # the pids once every spawn is asked for: a forked robot's comes with the launcher's
        # answer, which the next spawn need not wait for
        self._record_pids({name: self.processes[name].pid for name in self.specs})

    def _specs(self, endpoint: dict[str, str], scenario_path: Path) -> dict[str, ProcessSpec]:
        """What to start for every process, placed on its host. A process on this machine
        reads the scenario file; one on a remote host asks the orchestrator for its part over
        Zenoh, and a remote world keeps its results in the host's own folder."""
        o, top = self.options, self.topology
        orchestrator = endpoint.get(keys.ORCHESTRATOR, "")
        specs = {keys.WORLD: self._spec(
            keys.WORLD, "world", [orchestrator], endpoint, scenario_path,
            out=str(self.out) if top.is_local(keys.WORLD) else None,
            frames=o.dashboard is not None, pace=o.pace,
                                    bodies=o.bodies, ros2_publish=o.ros2_publish)}
        if o.dashboard is not None:
            d = o.dashboard
            specs[keys.DASHBOARD] = self._spec(
                keys.DASHBOARD, "dashboard", [orchestrator, endpoint.get(keys.WORLD, "")],
                endpoint, scenario_path, web=d.web, native=d.native, web_port=d.web_port,
                grpc_port=d.grpc_port, bind=d.bind,
                out=str(self.out / "logs") if top.is_local(keys.DASHBOARD) else None)
        for i, rid in enumerate(self.scenario.robot_ids):
            connect = [orchestrator, endpoint.get(keys.WORLD, "")]
            rejoin = []
            for nid, _ in self.scenario.neighbours(rid):
                # one connection per graph edge; a robot that rejoins (restart, thaw) dials the
                # other neighbours too rather than wait for them to dial it again (their retry
                # may hang on the connection a frozen process accepted but never answered)
                (connect if self.scenario.index_of(nid) < i else rejoin).append(endpoint.get(nid, ""))
            specs[rid] = self._spec(rid, "agent", connect, endpoint, scenario_path,
                                    rejoin_connect=tuple(rejoin))
        return specs

    def _spec(self, name: str, role: str, connect: list[str], endpoint: dict[str, str],
              scenario_path: Path, **extra: Any) -> ProcessSpec:
        top = self.topology
        local = top.is_local(name)
        secure = top.client_of_router(name)
        if secure is not None:          # a client of its host's router, nothing else
            connect, tls = secure
            extra.pop("rejoin_connect", None)
            extra.update(tls)
        zenoh_config = self.options.zenoh_config
        return ProcessSpec(
            self.run, name, role, tuple(connect), listen=endpoint.get(name, ""),
            realtime=self.options.realtime, start_timeout=self.start_timeout + 5.0,
            clock_offset_s=top.clock_offsets.get(top.placement[name], 0.0),
            scenario=str(scenario_path) if local else None,
            zenoh_config=str(zenoh_config) if local and zenoh_config else None, **extra)

    def _record_pid(self, name: str, pid: int) -> None:
        """`pids.json`: every process the run started (a restarted robot as `<id>.restart`)."""
        self._record_pids({name: pid})

    def _record_pids(self, pids: dict[str, int]) -> None:
        """Several at once: one write of the file (each is synced to disk)."""
        self.pids.update(pids)
        write_json(self.out / "pids.json", self.pids)

    def _stop(self, inbox: RunInbox, control: Any, failure: BaseException | None,
              lingering: ProcessHandle | None, stats: dict[str, Any] | None
              ) -> tuple[dict[str, Any], BaseException | None]:
        """Stop every process it started; return the statistics they sent and what ended the
        run. After a failure or an interrupt the processes get the stop and SALVAGE_GRACE_S to
        act on it, then SIGTERM and SIGKILL. An interrupt here kills every process at once; if
        it is the second, it is raised."""
        try:
            if isinstance(failure, KeyboardInterrupt):
                print("fleet run: interrupted; stopping every process and saving the steps "
                      "done (interrupt again to kill them at once)", file=sys.stderr, flush=True)
            self.nemesis.heal()
            try:
                self._command(control, "stop")
            except Exception:  # the session may be unusable on an interrupt; stop_all acts
                pass
            others = [p for p in self.processes.values() if p is not lingering] + \
                self.nemesis.retired
            if stats is not None:          # the run got to its stop: a normal exit
                stop_all(others, grace_s=EXIT_GRACE_S)
                return stats, failure
            stop_all(others, grace_s=SALVAGE_GRACE_S)
            return inbox.collect_stats(self._stats_needed(), timeout=0.2), failure
        except KeyboardInterrupt as err:
            self._kill_all()
            if isinstance(failure, KeyboardInterrupt):
                raise
            return stats or {"run": self.run, "processes": {}, "missing": [], "links": []}, err

    def _kill_all(self) -> None:
        """SIGKILL to every process it started, whatever further signals arrive meanwhile."""
        everyone = list(self.processes.values()) + self.nemesis.retired
        while True:
            try:
                for p in everyone:
                    p.send_signal(signal.SIGCONT)      # a frozen process cannot even die
                    p.send_signal(signal.SIGKILL)
                for p in everyone:
                    p.wait(1.0)
                # what a killed process was writing stays under its temporary name
                remove_leftover_writes(self.out)
                return
            except KeyboardInterrupt:
                continue

    def _own_stats(self, run: _Run) -> dict[str, Any]:
        """The orchestrator's part of stats.json."""
        return {"startup_s": run.startup_s, "run_s": run.run_s,
                "machine_busy": self.machine_busy,
                "exit_codes": {n: p.poll() for n, p in self.processes.items()},
                "nemesis": self.nemesis.log, "nemesis_refused": self.nemesis.refused,
                "hosts_lost": self.topology.hosts_lost, "robot_stops": self.stopper.stops,
                "killed": sorted(set(self.nemesis.killed))}


def run_fleet(s: Scenario, out: Path, options: FleetOptions | None = None,
              **fields: Any) -> FleetResult:
    """Run the scenario as processes, with `options` (or its fields given by name). Raises
    OutputError (before anything runs) for an `out` that cannot be used, FleetError with a
    clear message on failure and FleetInterrupted on SIGINT/SIGTERM, after saving what it
    could (their `saved` says what, where); in every case no process it started is left
    behind, except a web dashboard that the caller asked for, returned in the result for the
    caller to stop."""
    options = replace(options or FleetOptions(), **fields)
    load_law(s.controller.law)     # a law the robots cannot import is refused before any starts
    return FleetRun(s, out, options).execute()
