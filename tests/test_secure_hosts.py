"""A secure run across three hosts (network namespaces with private addresses that exist only
inside them): each host's daemon is a router that only an orchestrator's certificate may ask
anything, each host runs a router of the run with the rules made from the scenario, the run's
processes are its clients, and intruders on one host's network get nothing in or out.

Every check of what an intruder achieved is made on what the receivers got (their counters,
the intruder's own subscriptions, the routers' denials, the trajectory), never on what the
sender's calls returned (a denied put returns OK)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time


from conftest import ROOT
from netns import NetnsHosts
from orchestrator.security.certs import make_certs
from orchestrator.run.topology import place
from engine.runner import simulate
from protocol.wire import keys
from protocol.scenario.loading import load_scenario
from test_hosts import (_assert_equal, _start_fleet_run_in, assert_missed_periods_are_the_worlds,
                        needs_netns, six_robots)
from watched_run import RELEASED_LINE, WatchedRun

ROUTER_LINE = re.compile(r"host (\w+): run (\S+): router on (tls/\S+) \(pid (\d+)\)")


def _wait_for(what: str, condition, timeout: float = 120.0, proc=None):
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"fleet run ended ({proc.returncode}) before {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"not {what} after {timeout} s")
        time.sleep(0.05)


def _routers(net: NetnsHosts) -> dict[str, tuple[str, str, int]]:
    """host -> (run, router endpoint, router pid), from the daemons' logs."""
    found = {}
    for host in net.names:
        for match in ROUTER_LINE.finditer((net.workdir / f"{host}.daemon.log").read_text()):
            found[match[1]] = (match[2], match[3], int(match[4]))
    return found


def _listeners(net: NetnsHosts, host: str) -> set[int]:
    """The pids that hold a listening TCP socket in a host's namespace."""
    done = subprocess.run(["ip", "netns", "exec", net.namespace(host), "ss", "-Hltnp"],
                          capture_output=True, text=True, check=True)
    return {int(pid) for pid in re.findall(r"pid=(\d+)", done.stdout)}


@needs_netns
def test_a_secure_run_over_three_hosts_equals_the_reference_while_intruders_try(
        tmp_path) -> None:
    config = six_robots(tmp_path, duration=30.0, **{
        "process_events": [{"action": "kill", "robot": "r3", "at": 3.0},
                           {"action": "restart", "robot": "r3", "at": 6.0}],
        "on_robot_loss": {"action": "continue"}})
    s = load_scenario(config)
    # each host holds only its own processes' keys (r3's, restarted on its host, included)
    net = NetnsHosts(3, tmp_path, certs=tmp_path / "certs", machine_folders=True)
    make_certs(net.certs, s.robot_ids, net.names, {h: [net.address(h)] for h in net.names},
               placement=place(s, net.names, dict(s.placement), list(s.robot_ids)))
    rogue = tmp_path / "rogue"
    make_certs(rogue, s.robot_ids, net.names)       # the same names, another CA
    out = tmp_path / "run"
    with net:
        # held mid-run (r3 killed at step 120, not yet restarted at 240) until the intruder has
        # done its worst: however fast the machine steps, every forgery meets a running fleet
        fleet = WatchedRun(_start_fleet_run_in(net, config, out, "--hold-at", "200"))
        proc = fleet.proc
        intruder = None
        try:
            assert fleet.wait_held() == 200
            routers = _wait_for("every host's router up",
                                lambda: len(_routers(net)) == 3 and _routers(net), proc=proc)
            run, endpoint, _ = routers["h2"]
            # the intruder holds r1's key (from the whole set: h2's folder has none of r1's)
            intruder = net.run_in("h2", [
                sys.executable, str(ROOT / "tests" / "secure_intruder.py"), "--router",
                endpoint, "--port", endpoint.rsplit(":", 1)[1], "--certs", str(net.certs),
                "--rogue", str(rogue), "--run", run, "--robots", ",".join(s.robot_ids),
                "--steps", str(s.steps), "--rounds", "50", "--daemon", net.endpoint("h2"),
                "--host", "h2"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            intruder.stdin.write("\n")          # no run key: it never left the fleet
            intruder.stdin.close()
            intruder.stdin = None
            assert intruder.stdout.readline().strip() == "first round sent"
            # while the run goes on: nothing of it listens but the daemons and the routers
            assert proc.poll() is None
            for host in net.names:
                allowed = {net.daemons[host].pid, routers[host][2]}
                assert _listeners(net, host) <= allowed, (host, _listeners(net, host))
            report = json.loads(intruder.communicate(timeout=120)[0].strip().splitlines()[-1])
            assert proc.poll() is None, "the held run ended before the intruder was done"
            since = fleet.mark()
            fleet.release()
            fleet.wait_for_line(RELEASED_LINE, "the release", since=since)
            code = fleet.wait(timeout=240)
        finally:
            for p in (proc, intruder):
                if p is not None and p.poll() is None:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait(5)
        assert code == 0, fleet.stderr()
        for host in net.names:
            assert net.run_processes_in(host) == [], host
    assert net.left_behind == {}

    _assert_equal(out, simulate(s).arrays())
    stats = json.loads((out / "stats.json").read_text())
    assert [(e["event"], e["robot"]) for e in stats["orchestrator"]["nemesis"]] == [
        ("kill", "r3"), ("restart", "r3")]
    assert set(report["outsiders"]) == {"no_certificate", "other_ca", "plain_tcp"}
    assert all(v.startswith("refused") for v in report["outsiders"].values()), report
    assert report["received"] == {}             # neither an outsider nor r1's spy got a sample
    assert report["daemon_replies"] == []       # r1 may ask a host daemon nothing
    forged = [keys.state(run, "r2"), keys.command(run, "r2"), keys.control(run)]
    assert all(report["sent"][key] == 50 for key in forged), report["sent"]
    sent_by = {row["key"]: row["sent"] for row in stats["links"]}
    for row in stats["links"]:           # the receivers got only what the true sender sent
        if row["key"] in forged:
            assert 0 < row["received"] <= sent_by[row["key"]], row
            assert row["rejected"] == 0, row
    denied = stats["routers"]["h2"]
    for key in forged:                  # h2's router stopped every forgery it was handed
        assert denied["by_key"][key] == 50, denied
    assert denied["by_key"]["fleet/**"] >= 1
    assert set(denied["by_identity"]) == {"r1 put ingress", "r1 declare_subscriber ingress",
                                          "r1 liveliness_token ingress"}, denied
    assert {stats["routers"][h]["denied"] for h in ("h1", "h3")} == {0}
    rules = json.loads((out / "access_rules.json5").read_text())
    assert rules["default_permission"] == "deny"
    for log in (out / "logs").iterdir():
        text = log.read_text(errors="replace")
        assert "PRIVATE KEY" not in text and "BEGIN CERTIFICATE" not in text, log


@needs_netns
def test_a_realtime_secure_run_over_three_hosts_reports_its_health(tmp_path) -> None:
    # 10 Hz, not the case's 40: each message crosses two routers with TLS and the rules, and
    # under a full suite's load on 2 cores 40 Hz missed most periods (80 % once); the claim
    # here is that health is measured and reported, at a rate the machine can hold
    config = six_robots(tmp_path, duration=4.0, dt=0.1)
    s = load_scenario(config)
    net = NetnsHosts(3, tmp_path, certs=tmp_path / "certs", machine_folders=True)
    make_certs(net.certs, s.robot_ids, net.names, {h: [net.address(h)] for h in net.names},
               placement=place(s, net.names, dict(s.placement), list(s.robot_ids)))
    with net:
        proc = _start_fleet_run_in(net, config, tmp_path / "rt", "--realtime")
        try:
            _, stderr = proc.communicate(timeout=240)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        assert proc.returncode == 0, stderr
        for host in net.names:
            assert net.run_processes_in(host) == [], host
    assert net.left_behind == {}
    metrics = json.loads((tmp_path / "rt" / "metrics.json").read_text())
    assert metrics["engine"] == "fleet-realtime" and metrics["steps"] == 40
    assert_missed_periods_are_the_worlds(metrics, tmp_path / "rt", config)
    assert 0 < metrics["message_age_ms_p50_max"] < 1000
    stats = json.loads((tmp_path / "rt" / "stats.json").read_text())
    assert set(stats["routers"]) == set(net.names)
    assert all(r["denied"] == 0 for r in stats["routers"].values()), stats["routers"]
    computed = {name: p for name, p in stats["processes"].items() if name.startswith("r")}
    assert sorted(computed) == sorted(s.robot_ids)


# --- without namespaces: what a secure host refuses, and the command lines ---------------------


def _ask(daemon, **request) -> dict:
    import msgpack
    from orchestrator.hosts.daemon import RPC_VERSION
    reply = daemon.answer("k", msgpack.packb({"version": RPC_VERSION, **request}))
    return msgpack.unpackb(reply, raw=False)


def test_a_secure_host_starts_only_clients_of_its_run_router_with_its_own_files(
        tmp_path) -> None:
    from orchestrator.hosts.daemon import HostDaemon
    from orchestrator.run.process_spec import ProcessSpec
    certs = tmp_path / "certs"
    make_certs(certs, ["r1"], ["h1"])
    daemon = HostDaemon("h1", "127.0.0.1", range(17100, 17110), tmp_path / "work", certs)
    assert _ask(daemon, op="hello")["secure"] is True
    reserved = _ask(daemon, op="reserve", run="x", names=["router"])["endpoints"]["router"]
    assert reserved.startswith("tls/127.0.0.1:")
    for rules, why in (({"enabled": True, "default_permission": "allow"}, "deny by default"),
                       ({"enabled": False, "default_permission": "deny"}, "enabled"),
                       ("everything", "deny by default")):
        reply = _ask(daemon, op="router", run="x", rules=rules, connect=[])
        assert not reply["ok"] and why in reply["error"], reply
    reply = _ask(daemon, op="router", run="x", rules={"enabled": True,
                                                      "default_permission": "deny"},
                 connect=["tcp/10.0.0.9:7447"])
    assert not reply["ok"] and "tls/" in reply["error"]
    plain = ProcessSpec("x", "r1", "agent", ("tcp/127.0.0.1:9",), listen="tcp/127.0.0.1:8")
    reply = _ask(daemon, op="spawn", run="x", spec=plain.to_wire(), key=bytes(32))
    assert not reply["ok"] and "clients of its run's router (not started)" in reply["error"]
    assert daemon.runs["x"].processes == {}
    assert _ask(daemon, op="check_identities", names=["r1", "world"])["ok"]
    (certs / "world.key").unlink()
    reply = _ask(daemon, op="check_identities", names=["r1", "world"])
    assert not reply["ok"] and "certificate of world on host h1" in reply["error"]
    assert "world.key: no such file" in reply["error"]


def test_each_machine_gets_only_the_keys_of_what_runs_there(tmp_path) -> None:
    """`fleet certs --hosts`: each host's folder holds the CA's certificate, every router's
    certificate, its own router's key and the pairs of exactly the processes the run places on
    it (the scenario's placement, else round robin); the orchestrator's only its own; no
    folder the CA's key. A host daemon given its folder takes what is placed on it and refuses
    the rest, naming the file."""
    from orchestrator.hosts.daemon import HostDaemon
    config = six_robots(tmp_path, placement={"r4": "h3"})
    certs = tmp_path / "certs"
    cli = [sys.executable, "-m", "orchestrator.cli", "certs", str(certs), "--scenario",
           str(config), "--hosts", "h1,h2,h3"]
    done = subprocess.run(cli, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    on = {"h1": ["r1", "dashboard", "world"], "h2": ["r2", "r5"], "h3": ["r3", "r4", "r6"]}
    routers = {"fleet-ca.pem", "host-h1.pem", "host-h2.pem", "host-h3.pem"}
    for host, placed in on.items():
        folder = certs / "hosts" / host
        assert {p.name for p in folder.iterdir()} == routers | {f"host-{host}.key"} | {
            f"{p}.{ext}" for p in placed for ext in ("pem", "key")}, host
        assert folder.stat().st_mode & 0o777 == 0o700
        assert all(p.stat().st_mode & 0o777 == 0o600 for p in folder.iterdir())
        for p in folder.iterdir():       # copies of the fleet's files, not new identities
            assert p.read_bytes() == (certs / p.name).read_bytes(), p
        assert f"{folder}: for host {host} ({', '.join(placed)}, host-{host})" in done.stdout
    assert {p.name for p in (certs / "orchestrator").iterdir()} == {
        "fleet-ca.pem", "orchestrator.pem", "orchestrator.key"}

    daemon = HostDaemon("h2", "127.0.0.1", range(17100, 17110), tmp_path / "work",
                        certs / "hosts" / "h2")
    assert _ask(daemon, op="check_identities", names=["r2", "r5"])["ok"]
    reply = _ask(daemon, op="check_identities", names=["r2", "r3"])
    assert not reply["ok"] and "certificate of r3 on host h2" in reply["error"]
    assert "r3.pem: no such file" in reply["error"] and "another order" in reply["error"]

    # a host given the folder of every host's folders is pointed to its own
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "host", "--name", "h2",
                           "--listen", "tls/127.0.0.1:9", "--certs", str(certs / "hosts")],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert f"this host's own folder is {certs / 'hosts' / 'h2'}?" in done.stderr

    # made again for another placement: refused without --force; with it, no key of the
    # old placement is left in a host's folder
    assert subprocess.run(cli, cwd=ROOT, capture_output=True).returncode == 2
    done = subprocess.run([*cli[:-1], "h3,h2,h1", "--force"], cwd=ROOT, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (certs / "hosts" / "h1").glob("r*")) == [
        "r3.key", "r3.pem", "r6.key", "r6.pem"]
    assert not list((certs / "hosts" / "h1").glob("world.*"))  # the world is on h3 now
    # and made again for two hosts: the third host's folder of before is gone
    done = subprocess.run([*cli[:-1], "h1,h2", "--force"], cwd=ROOT, capture_output=True,
                          text=True)
    assert done.returncode == 2, done.stdout     # r4's placement names h3
    config.write_text(config.read_text().replace("r4: h3", "r4: h2"))
    done = subprocess.run([*cli[:-1], "h1,h2", "--force"], cwd=ROOT, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (certs / "hosts").iterdir()) == ["h1", "h2"]


def test_secure_runs_across_hosts_refuse_what_would_open_them(tmp_path) -> None:
    certs = tmp_path / "certs"
    make_certs(certs, ["r1", "r2", "r3", "r4"], ["h1"])
    run = [sys.executable, "-m", "orchestrator.cli", "run", "configs/paper-4-agents.yaml",
           "--out", str(tmp_path / "out"), "--hosts", "h1"]
    for extra, message in (
            (["--certs", str(certs), "--connect", "tls/127.0.0.1:9", "--listen",
              "tcp/127.0.0.1:9"], "listens nowhere on this machine: drop --listen"),
            (["--connect", "tls/127.0.0.1:9"], "secure by default: needs --certs DIR"),
            (["--certs", str(certs), "--connect", "tcp/127.0.0.1:9"],
             "over tls/ endpoints: --connect tcp/127.0.0.1:9")):
        done = subprocess.run(run + extra, cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert done.returncode != 0 and message in done.stderr, (extra, done.stderr)
    host = [sys.executable, "-m", "orchestrator.cli", "host", "--name", "h1"]
    done = subprocess.run(host + ["--listen", "tcp/127.0.0.1:9", "--certs", str(certs)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "tls/ only" in done.stderr, done.stderr
    done = subprocess.run(host[:-1] + ["h9", "--listen", "tls/127.0.0.1:9", "--certs",
                                       str(certs)], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2 and "host-h9.pem: no such file" in done.stderr, done.stderr
    assert "BEGIN" not in done.stderr
