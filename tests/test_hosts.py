"""A fleet across machines: `fleet host` daemons, placement, parameters and results over Zenoh.

On loopback (any machine): two daemons on 127.0.0.1, no shared files between the processes
they start and the orchestrator's run folder but what crosses Zenoh. In network namespaces
(root): three hosts with addresses of a private range that exist only inside the namespaces
the test creates and removes (`tests/netns.py`); the orchestrator runs in the first one."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, ROOT, wait_for
from netns import NetnsHosts, why_not_available
from watched_run import RELEASED_LINE, WatchedRun
from orchestrator.run.outcome import FleetError
from orchestrator.run.topology import place
from orchestrator.run.fleet_run import run_fleet
from engine.runner import simulate
from orchestrator.hosts.client import RemoteHost
from protocol.scenario.loading import load_scenario

NETNS = why_not_available()
needs_netns = pytest.mark.skipif(NETNS is not None, reason=NETNS or "")


def _assert_equal(out: Path, reference: dict) -> None:
    with np.load(out / "trajectory.npz") as fleet:
        assert sorted(fleet.files) == sorted(reference)
        for key, expected in reference.items():
            assert np.array_equal(fleet[key], expected), key


def six_robots(tmp_path: Path, file: str = "six.yaml", **extra) -> Path:
    """The 10-agent case cut to r1..r6 (a connected tree), 10 s."""
    raw = yaml.safe_load((CONFIGS / "paper-10-agents.yaml").read_text())
    keep = {f"r{i}" for i in range(1, 7)}
    raw["name"] = "six-robots"
    raw["robots"] = [r for r in raw["robots"] if r["id"] in keep]
    raw["graph"]["edges"] = [e for e in raw["graph"]["edges"] if set(e[:2]) <= keep]
    raw["duration"] = 10.0
    raw.update(extra)
    path = tmp_path / file
    path.write_text(yaml.safe_dump(raw))
    return path


def test_placement_is_round_robin_unless_the_scenario_says() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    assert place(s, ["a", "b", "c"], {}, list(s.robot_ids)) == {
        "world": "a", "dashboard": "a", "r1": "a", "r2": "b", "r3": "c", "r4": "a"}
    assert place(s, ["a", "b"], {"world": "b", "r1": "b"}, list(s.robot_ids))["r1"] == "b"
    with pytest.raises(FleetError, match="placement names host.*zz"):
        place(s, ["a"], {"r2": "zz"}, list(s.robot_ids))


def free_port_range(size: int) -> int:
    """The first of `size` consecutive ports, all free on 127.0.0.1 now, below the kernel's
    ephemeral range and at a random place: two test runs at once (or a test beside a fleet)
    do not hand out the same ports, as a fixed range did."""
    import random
    import socket
    for _ in range(200):
        base = random.randrange(20000, 32000 - size)
        socks = []
        try:
            for port in range(base, base + size):
                sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(sock)
                sock.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
    raise RuntimeError(f"no {size} consecutive free ports between 20000 and 32000")


class LoopbackHosts:
    """Two `fleet host` daemons on 127.0.0.1, each with its own folder and port range."""

    def __init__(self, tmp_path: Path, names=("h1", "h2")) -> None:
        from orchestrator.run.processes import free_ports
        self.names = list(names)
        ports = free_ports(len(self.names) + 1)
        self.endpoints = {n: f"tcp/127.0.0.1:{p}" for n, p in zip(self.names, ports)}
        self.orchestrator = f"tcp/127.0.0.1:{ports[-1]}"
        self.procs = {}
        base = free_port_range(200 * len(self.names))
        for i, name in enumerate(self.names):
            log = open(tmp_path / f"{name}.log", "wb")
            first = base + 200 * i
            self.procs[name] = subprocess.Popen(
                [sys.executable, "-m", "orchestrator.cli", "host", "--name", name, "--listen",
                 self.endpoints[name], "--ports", f"{first}-{first + 199}",
                 "--workdir", str(tmp_path / f"{name}-files")], cwd=ROOT, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True)

    def hosts(self) -> dict[str, RemoteHost]:
        return {n: RemoteHost(n) for n in self.names}

    def close(self) -> dict[str, int | None]:
        for proc in self.procs.values():
            proc.send_signal(signal.SIGTERM)
        codes = {}
        for name, proc in self.procs.items():
            try:
                codes[name] = proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                codes[name] = None
        return codes


def test_a_run_over_two_loopback_hosts_equals_the_reference_and_leaves_nothing(tmp_path) -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=4"])
    hosts = LoopbackHosts(tmp_path)
    try:
        result = run_fleet(s, tmp_path / "run", show_progress=False, hosts=hosts.hosts(),
                           listen=hosts.orchestrator, connect=list(hosts.endpoints.values()))
    finally:
        codes = hosts.close()
    _assert_equal(tmp_path / "run", simulate(s).arrays())
    assert codes == {"h1": 0, "h2": 0}
    info = result.stats["hosts"]
    assert info["h1"]["processes"] == ["world", "r1", "r3"] and info["h2"]["processes"] == ["r2"]
    for name in ("h1", "h2"):
        assert abs(info[name]["clock_offset_s"]) < 0.005        # one machine: no offset
        assert info[name]["clock_offset_uncertainty_s"] < 0.05
    for robot in s.robot_ids:     # every log came back over Zenoh
        assert f"{robot}: stopped after" in (tmp_path / "run" / "logs" / f"{robot}.log").read_text()
    # the hosts kept nothing of the run
    assert not any(any((tmp_path / f"{n}-files").glob("*/*")) for n in ("h1", "h2"))
    for pid in json.loads((tmp_path / "run" / "pids.json").read_text()).values():
        assert pid == os.getpid() or not Path(f"/proc/{pid}").exists()


def test_the_nemesis_freezes_and_thaws_a_robot_on_a_remote_host(tmp_path) -> None:
    """SIGSTOP and SIGCONT through the host's `signal` request, the `T` check through its
    `state`: the same run as on one machine, equal to `fleet sim`."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", [
        "duration=7", "on_robot_loss.action=continue", "on_robot_loss.command=hold",
        "process_events=[{action: freeze, robot: r2, at: 2}, {action: thaw, robot: r2, at: 4}]"])
    hosts = LoopbackHosts(tmp_path)
    try:
        result = run_fleet(s, tmp_path / "run", show_progress=False, hosts=hosts.hosts(),
                           listen=hosts.orchestrator, connect=list(hosts.endpoints.values()))
    finally:
        codes = hosts.close()
    assert codes == {"h1": 0, "h2": 0}
    _assert_equal(tmp_path / "run", simulate(s).arrays())
    assert result.stats["hosts"]["h2"]["processes"] == ["r2", "r4"]
    freeze, thaw = result.stats["orchestrator"]["nemesis"]
    assert (freeze["event"], freeze["step"], thaw["event"], thaw["step"]) == (
        "freeze", 80, "thaw", 160)
    assert "process state T" in freeze["result"] and "SIGCONT" in thaw["result"]
    assert all(code == 0 for code in result.stats["orchestrator"]["exit_codes"].values())


def _running(pid: int) -> bool:
    """A process that exists and is not a zombie."""
    try:
        return "Z" not in Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1][:3]
    except FileNotFoundError:
        return False


def test_hosts_tear_a_run_down_when_its_orchestrator_is_sigkilled(tmp_path) -> None:
    """No orphans: the orchestrator dies without a word mid-run; each host notices its token
    go and stops everything it started for that run; the hosts stay up, and say so."""
    config = six_robots(tmp_path, duration=30.0)
    hosts = LoopbackHosts(tmp_path)
    proc = None
    try:
        run = WatchedRun(subprocess.Popen(
            [sys.executable, "-m", "orchestrator.cli", "run", str(config), "--out",
             str(tmp_path / "run"), "--quiet", "--no-recording", "--no-figures", "--insecure",
             "--hosts", ",".join(hosts.names), "--listen", hosts.orchestrator,
             "--hold-at", "100", *[a for e in hosts.endpoints.values() for a in ("--connect", e)]],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            start_new_session=True))
        proc = run.proc
        assert run.wait_held(60) == 100            # mid-run, however fast the machine
        run_pids = [int(line.rsplit("pid ", 1)[1].rstrip(")\n")) for name in hosts.names
                    for line in (tmp_path / f"{name}.log").read_text().splitlines()
                    if "started" in line and "(pid" in line]
        assert len(run_pids) == 7                           # the world and 6 robots
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)
        wait_for(lambda: not any(_running(pid) for pid in run_pids), 10,
                 "every process of the run to go with its orchestrator",
                 what_else=lambda: [pid for pid in run_pids if _running(pid)])
        for name in hosts.names:
            assert hosts.procs[name].poll() is None           # the daemons stay up
        wait_for(lambda: all("torn down (its orchestrator disappeared)" in
                             (tmp_path / f"{n}.log").read_text() for n in hosts.names), 10,
                 "every host to say it tore the run down")
    finally:
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        codes = hosts.close()
    assert codes == {"h1": 0, "h2": 0}


def test_a_host_that_is_not_up_is_a_clear_error_before_anything_starts(tmp_path) -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=2"])
    hosts = LoopbackHosts(tmp_path, names=("h1",))
    try:
        with pytest.raises(FleetError, match=r"host h9 is not up \(placed on it: r2\)"):
            run_fleet(s, tmp_path / "run", show_progress=False,
                      hosts={"h1": RemoteHost("h1"), "h9": RemoteHost("h9")},
                      listen=hosts.orchestrator, connect=list(hosts.endpoints.values()))
    finally:
        hosts.close()
    assert not (tmp_path / "run" / "pids.json").exists()       # nothing was started


def test_a_host_refuses_what_is_not_a_typed_request(tmp_path) -> None:
    """A spec naming a path, a shell command or an unknown role is refused by the host."""
    from orchestrator.run.process_spec import ProcessSpec, SpecError
    good = ProcessSpec("run-1", "r1", "agent", ("tcp/127.0.0.1:7000",)).to_wire()
    for bad in ({**good, "role": "sh"}, {**good, "connect": ["; rm -rf /"]},
                {**good, "scenario": "/etc/passwd"}, {**good, "name": "../x"},
                {**good, "start_timeout": float("nan")}, {**good, "version": 0},
                {**good, "pace": -1.0}, {**good, "pace": float("inf")}):
        with pytest.raises(SpecError):
            ProcessSpec.from_wire(bad)
    assert ProcessSpec.from_wire(good).scenario is None      # never a path from the wire


# --- network namespaces -------------------------------------------------------------------------


def _start_fleet_run_in(net: NetnsHosts, config: Path, out: Path,
                        *extra: str, quiet: bool = True) -> subprocess.Popen:
    """`fleet run --hosts` of every namespace host, started in the first one, its output
    piped: secure when the hosts are (their certificates), else the plain topology."""
    topology = ["--secure", "--certs", str(net.certs_of(None))] if net.certs else [
        "--insecure", "--listen", net.orchestrator_endpoint]
    return net.run_in(net.names[0], [
        sys.executable, "-m", "orchestrator.cli", "run", str(config), "--out", str(out),
        *(["--quiet"] if quiet else []), "--no-recording", "--no-figures", *topology,
        "--hosts", ",".join(net.names), *net.connect_args(), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _fleet_run_in(net: NetnsHosts, config: Path, out: Path, *extra: str,
                  timeout: float = 240) -> subprocess.CompletedProcess:
    proc = _start_fleet_run_in(net, config, out, *extra)
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


@needs_netns
def test_six_robots_over_three_netns_hosts_equal_one_host_and_the_reference(tmp_path) -> None:
    faulty = six_robots(tmp_path, "faulty.yaml", duration=6.0, **{
        "faults": [{"model": "loss", "probability": 0.2}],
        "process_events": [{"action": "kill", "robot": "r3", "at": 3.0},
                            {"action": "restart", "robot": "r3", "at": 5.0}],
        "on_robot_loss": {"action": "continue"}})
    clean = six_robots(tmp_path, duration=6.0)
    with NetnsHosts(3, tmp_path) as net:
        for config, name in ((clean, "clean"), (faulty, "faulty")):
            done = _fleet_run_in(net, config, tmp_path / name)
            assert done.returncode == 0, done.stderr
            s = load_scenario(config)
            reference = simulate(s).arrays()
            _assert_equal(tmp_path / name, reference)
            stats = json.loads((tmp_path / name / "stats.json").read_text())
            placed = {h: stats["hosts"][h]["processes"] for h in net.names}
            assert placed == {"h1": ["world", "r1", "r4"], "h2": ["r2", "r5"],
                              "h3": ["r3", "r6"]}
            for h in net.names:
                assert abs(stats["hosts"][h]["clock_offset_s"]) < 0.005
            for h in net.names:
                assert net.run_processes_in(h) == [], h       # the run left nothing
        nemesis = stats["orchestrator"]["nemesis"]
        assert [(e["event"], e["robot"], e["step"]) for e in nemesis] == [
            ("kill", "r3", 120), ("restart", "r3", 200)]
        assert "r3: stopped after" in (tmp_path / "faulty" / "logs" / "r3.restart.log").read_text()
        single = tmp_path / "single"
        run_fleet(load_scenario(clean), single, show_progress=False)
        _assert_equal(single, simulate(load_scenario(clean)).arrays())
    assert net.left_behind == {}


def assert_missed_periods_are_the_worlds(metrics: dict, out: Path, config: Path) -> None:
    """How many periods a loaded machine misses is its speed, not the claim: the reported
    count and fraction are the world's own count of missed robot-periods, each one named."""
    s = load_scenario(config)
    slots = s.steps * len(s.robots)
    world = json.loads((out / "stats.json").read_text())["processes"]["world"]
    assert metrics["missed_periods"] == world["missed_commands"] <= slots
    assert metrics["missed_period_fraction"] == world["missed_commands"] / slots
    assert len(world["missed_at"]) == min(world["missed_commands"], 1000)
    assert all(0 <= k < s.steps and robot in s.robot_ids for k, robot in world["missed_at"])


@needs_netns
def test_a_realtime_run_over_three_netns_hosts_reports_its_health(tmp_path) -> None:
    config = six_robots(tmp_path, duration=4.0)
    with NetnsHosts(3, tmp_path) as net:
        done = _fleet_run_in(net, config, tmp_path / "rt", "--realtime")
        assert done.returncode == 0, done.stderr
        metrics = json.loads((tmp_path / "rt" / "metrics.json").read_text())
        assert metrics["engine"] == "fleet-realtime" and metrics["steps"] == 160
        assert_missed_periods_are_the_worlds(metrics, tmp_path / "rt", config)
        assert metrics["message_age_ms_p99_max"] is not None
        assert 0 < metrics["message_age_ms_p50_max"] < 1000
    assert net.left_behind == {}


def _started_pid(net: NetnsHosts, host: str, name: str) -> int:
    """The pid a host's daemon started a process of the run under (from its log)."""
    found = re.findall(rf"started {name} \(pid (\d+)\)",
                       (net.workdir / f"{host}.daemon.log").read_text())
    assert found, f"{host} started no {name}"
    return int(found[-1])


HOST_LOSS_MOMENTS = [
    # (clock, what runs on h3 besides r3 and r6, the moment h3 is killed, on_robot_loss)
    ("lockstep", "", "held: every robot waits for its sensing", "abort"),
    ("lockstep", "", "held: every robot waits for its sensing", "continue"),
    ("lockstep", "", "mid-step: the world waits for r3's and r6's commands", "abort"),
    ("lockstep", "world", "held: the world waits before its step", "abort"),
    ("realtime", "", "running", "abort"),
    ("realtime", "world", "running", "abort"),
]


@needs_netns
@pytest.mark.parametrize("clock, also_on_h3, moment, policy", HOST_LOSS_MOMENTS,
                         ids=[f"{c}-{'world-' if w else ''}{m.split(':')[0]}-{p}"
                              for c, w, m, p in HOST_LOSS_MOMENTS])
def test_a_host_killed_mid_run_is_named_with_its_robots(tmp_path, clock, also_on_h3, moment,
                                                        policy) -> None:
    """Whichever process notices first (the world, a robot waiting for a neighbour, the
    orchestrator), the run's error and status.json name the host lost and what went with it.
    A lockstep run is held before step 100 (or, mid-step, released with r3 and r6 stopped so
    that the world waits for their commands) when h3 is killed; a realtime run lasts its 10 s
    of wall time whatever the machine's speed."""
    placement = {"placement": {"world": "h3"}} if also_on_h3 == "world" else {}
    config = six_robots(tmp_path, duration=10.0 if clock == "realtime" else 30.0,
                        on_robot_loss={"action": policy}, **placement)
    went = sorted(["r3", "r6", *([also_on_h3] if also_on_h3 else [])])
    extra = ["--realtime"] if clock == "realtime" else ["--hold-at", "100"]
    with NetnsHosts(3, tmp_path) as net:
        run = WatchedRun(_start_fleet_run_in(net, config, tmp_path / "run", *extra,
                                             quiet=False))
        try:
            if clock == "realtime":
                run.wait_until_stepped()
            else:
                assert run.wait_held() == 100
            if moment.startswith("mid-step"):
                for robot in ("r3", "r6"):
                    os.kill(_started_pid(net, "h3", robot), signal.SIGSTOP)
                since = run.mark()
                run.release()
                run.wait_for_line(RELEASED_LINE, "the release", since=since)
            since = run.mark()
            net.kill_host("h3")
            run.wait_for_line(f"host h3 was lost; with it: {', '.join(went)}$",
                              "the orchestrator's word on h3", since=since)
            if policy == "continue":
                run.release()
            code = run.wait(timeout=120)
        finally:
            run.kill()
        stderr = run.stderr()
        status = json.loads((tmp_path / "run" / "status.json").read_text())
        assert status["hosts_lost"] == [{"host": "h3", "processes": went}], status
        if policy == "abort" or also_on_h3 == "world":
            assert code == 1, stderr
            error = next(line for line in stderr.splitlines() if "fleet run: error:" in line)
            assert error.startswith(f"fleet run: error: host h3 was lost; with it: "
                                    f"{', '.join(went)}"), stderr
            assert status["status"] == "failed"
            assert status["reason"].startswith(f"host h3 was lost; with it: {', '.join(went)}")
            if clock == "lockstep" and not also_on_h3:
                assert status["steps_done"] == 100, status   # held there, or stuck in it
        else:
            assert code == 0, stderr
            stats = json.loads((tmp_path / "run" / "stats.json").read_text())
            assert [h["host"] for h in stats["orchestrator"]["hosts_lost"]] == ["h3"]
            with np.load(tmp_path / "run" / "trajectory.npz") as saved:
                live = saved["live"]
                assert saved["pose"].shape[0] == 1200
            ids = load_scenario(config).robot_ids
            assert not live[-1, ids.index("r3")] and not live[-1, ids.index("r6")]
            assert live[-1, ids.index("r2")] and live[99, ids.index("r3")]
        for h in ("h1", "h2"):
            assert net.run_processes_in(h) == [], h
    assert set(net.left_behind) <= {"h3"}


@needs_netns
def test_an_interrupted_run_over_netns_hosts_leaves_no_process(tmp_path) -> None:
    config = six_robots(tmp_path, duration=60.0)
    with NetnsHosts(3, tmp_path) as net:
        run = WatchedRun(_start_fleet_run_in(net, config, tmp_path / "run", "--hold-at", "100"))
        try:
            assert run.wait_held() == 100
            assert all(net.run_processes_in(h) for h in net.names)
            run.proc.send_signal(signal.SIGINT)
            code = run.wait(timeout=60)
        finally:
            run.kill()
        assert code == 130, run.stderr()
        deadline = time.monotonic() + 10
        while any(net.run_processes_in(h) for h in net.names):
            assert time.monotonic() < deadline, {h: net.run_processes_in(h) for h in net.names}
            time.sleep(0.1)
        status = json.loads((tmp_path / "run" / "status.json").read_text())
        assert status["status"] == "interrupted" and status["steps_done"] == 100, status
    assert net.left_behind == {}
