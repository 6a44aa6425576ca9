"""Secure runs: certificates, access rules made from the scenario, and intruders against a
live fleet whose processes are clients of one router over mutual TLS.

Every check of what an intruder achieved is made on what the receivers got (their counters,
the spy's samples, the trajectory), never on what the sender's calls returned (a denied put
returns OK)."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIGS, ROOT
from orchestrator.security.certs import CertsError, make_certs
from orchestrator.run.hold import HoldSwitch
from orchestrator.run.outcome import FleetError
from orchestrator.run.fleet_run import run_fleet
from engine.runner import simulate
from orchestrator.security.router import DenialCounter
from protocol.wire import keys
from protocol.session.access_rules import access_control, grants
from protocol.scenario.loading import load_scenario
from test_intruders import listening_endpoints


def _assert_equal_to_sim(s, out: Path) -> None:
    reference = simulate(s).arrays()
    with np.load(out / "trajectory.npz") as fleet:
        assert sorted(fleet.files) == sorted(reference)
        for key, expected in reference.items():
            assert np.array_equal(fleet[key], expected), key


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    folder = tmp_path_factory.mktemp("certs")
    make_certs(folder, s.robot_ids, ["local"])
    return folder


def test_certs_are_owner_only_named_by_identity_and_never_overwritten(tmp_path) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec
    written = make_certs(tmp_path / "c", ["r1", "r2"], ["local", "h2"],
                         {"local": [], "h2": ["10.1.2.3"]})
    assert {p.name for p in written} == {f"{n}.{e}" for n in (
        "fleet-ca", "r1", "r2", "world", "dashboard", "orchestrator", "host-local", "host-h2")
        for e in ("pem", "key")}
    for path in written:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    ca = x509.load_pem_x509_certificate((tmp_path / "c" / "fleet-ca.pem").read_bytes())
    for name in ("r1", "host-h2", "orchestrator"):
        cert = x509.load_pem_x509_certificate((tmp_path / "c" / f"{name}.pem").read_bytes())
        assert cert.subject.rfc4514_string() == f"CN={name}"
        assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey)
        assert cert.public_key().curve.name == "secp256r1"
        cert.verify_directly_issued_by(ca)
    san = x509.load_pem_x509_certificate((tmp_path / "c" / "host-h2.pem").read_bytes()
                                         ).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1",
                                                                         "10.1.2.3"}
    assert san.get_values_for_type(x509.DNSName) == ["localhost"]
    before = (tmp_path / "c" / "r1.key").read_bytes()
    with pytest.raises(CertsError, match="exists.*--force"):
        make_certs(tmp_path / "c", ["r1", "r2"], ["local"])
    assert (tmp_path / "c" / "r1.key").read_bytes() == before
    make_certs(tmp_path / "c", ["r1", "r2"], ["local"], force=True)
    assert (tmp_path / "c" / "r1.key").read_bytes() != before
    with pytest.raises(CertsError, match="'world' would name two processes"):
        make_certs(tmp_path / "d", ["r1", "world"], ["local"])


def test_fleet_certs_command(tmp_path) -> None:
    argv = [sys.executable, "-m", "orchestrator.cli", "certs", str(tmp_path / "c"),
            "--scenario", str(CONFIGS / "paper-3-line.yaml"), "--hosts", "a,b",
            "--address", "a=10.0.0.1"]
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (tmp_path / "c").glob("*.pem")) == sorted(
        f"{n}.pem" for n in ("fleet-ca", "r1", "r2", "r3", "world", "dashboard",
                             "orchestrator", "host-a", "host-b"))
    again = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    assert again.returncode == 2 and "--force" in again.stderr
    assert subprocess.run(argv + ["--force"], cwd=ROOT, capture_output=True).returncode == 0


def test_access_rules_give_each_identity_exact_keys_of_its_own() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    run = "run-1"
    g = grants(s, run, ["local"])
    assert g["r1"].put == [keys.state(run, "r1"), keys.command(run, "r1"),
                           keys.stats(run, "r1")]
    assert sorted(g["r1"].subscribe) == sorted([
        keys.sense(run, "r1"), keys.state(run, "r2"), keys.state(run, "r4"),
        keys.world_round(run), keys.control(run)])
    assert g["r1"].tokens == [keys.alive(run, "r1"), keys.ready(run, "r1")]
    assert sorted(g["r1"].watch) == sorted(keys.alive(run, w) for w in (
        "world", "orchestrator", "r2", "r4"))
    assert [who for who, x in g.items() if keys.control(run) in x.put] == ["orchestrator"]
    assert sorted(k.rsplit("/", 1)[-1] for k in g["world"].put) == sorted(
        ["sense"] * 4 + ["round", "progress", "nemesis", "world", "frame"])
    # the nemesis obeys the world only: it alone may put a request, the orchestrator hear it
    assert [who for who, x in g.items() if keys.nemesis(run) in x.put] == ["world"]
    assert [who for who, x in g.items() if keys.nemesis(run) in x.subscribe] == ["orchestrator"]
    assert g["dashboard"].subscribe == [keys.frame(run), keys.control(run)]
    acl = access_control(s, run, ["local"], ["host-local"])
    assert acl["default_permission"] == "deny"
    for rule in acl["rules"]:
        if not rule["id"].startswith("routers-"):
            assert all("*" not in k and k.startswith((f"fleet/{run}/", "fleet/hosts/local"))
                       for k in rule["key_exprs"]), rule
    assert {tuple(p["subjects"]) for p in acl["policies"]} == {
        (n,) for n in (*s.robot_ids, "world", "dashboard", "orchestrator", "routers")}


def test_the_denial_counter_takes_decisions_not_the_permission_tables() -> None:
    zid = "5d707c4e4ccdd88f34e28270ab00cab8"
    who = f"{zid} on Interface(lo)+CertCommonName(r1)+Transport(Tls)+{zid}"
    target = "zenoh::net::routing::interceptor::access_control:"
    lines = [f"T TRACE rx-0 ThreadId(09) {target} ACL (ingress): caching permissions for "
             "`fleet/x/robot/r1/state` ..."]
    lines += [f"T TRACE rx-0 ThreadId(09) {target} {who} is {v}authorized to {m} (ingress) on "
              "fleet/x/robot/r1/state" for v, m in (("un", "Query"), ("", "Put"),
                                                    ("un", "Declare/Undeclare Subscriber"))]
    lines += [
        f"T TRACE rx-0 ThreadId(09) {target} Using cached result: {zid} is authorized to Put "
        "(ingress) on fleet/x/robot/r1/state",
        # the cached decision above ended the block: this is a decision, not a table line
        f"T TRACE rx-0 ThreadId(09) {target} {who} is unauthorized to Delete (ingress) on "
        "fleet/x/robot/r1/state",
        f"T TRACE rx-1 ThreadId(10) {target} {who} is unauthorized to Put (ingress) on "
        "fleet/x/robot/r2/state",
        f"T TRACE rx-0 ThreadId(09) {target} Using cached result: {zid} is unauthorized to "
        "Declare Subscriber (ingress) on fleet/y/robot/r2/sense",
        "T ERROR rx-0 something else"]
    counter = DenialCounter()
    kept = [counter.feed(line) for line in lines]
    assert kept == [False, False, False, False, False, True, True, True, False]
    assert counter.allowed == 1
    assert counter.summary() == {"denied": 3, "by_identity": {
        "r1 declare_subscriber ingress": 1, "r1 delete ingress": 1, "r1 put ingress": 1},
        "by_key": {"fleet/x/robot/r1/state": 1, "fleet/x/robot/r2/state": 1,
                   "fleet/y/robot/r2/sense": 1}}
    assert counter.summary("fleet/x/")["denied"] == 2
    # the fast path (an allowed decision from the cache) comes to what the full one does: the
    # same lines with colour codes all take the full path
    lines += [f"T TRACE rx-0 ThreadId(09) {target} Using cached result: is authorized to x",
              f"Using cached result: {zid} is authorized to Put (ingress) on k, not {target}"]
    fast, full = DenialCounter(), DenialCounter()
    assert [fast.feed(line) for line in lines] == [full.feed("\x1b[2m" + line) for line in lines]
    assert (fast.allowed, fast.denied, fast.cn_of) == (full.allowed, full.denied, full.cn_of)
    assert fast.allowed == 1


def test_a_missing_or_unsafe_certificate_is_named_before_anything_starts(tmp_path,
                                                                         certs) -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=1"])
    broken = tmp_path / "certs"
    broken.mkdir()
    for path in certs.iterdir():
        (broken / path.name).write_bytes(path.read_bytes())
        (broken / path.name).chmod(0o600)
    (broken / "r3.key").unlink()
    with pytest.raises(FleetError, match=f"r3: {broken / 'r3.key'}: no such file"):
        run_fleet(s, tmp_path / "run", show_progress=False, certs=broken)
    assert not (tmp_path / "run").exists()        # nothing started, no folder
    (broken / "r3.key").write_bytes((certs / "r3.key").read_bytes())
    (broken / "r3.key").chmod(0o644)
    with pytest.raises(FleetError, match="r3.key: others may read this private key"):
        run_fleet(s, tmp_path / "run", show_progress=False, certs=broken)
    (broken / "r3.key").unlink()
    (broken / "r3.key").mkdir()                   # unreadable as a file, even by root
    with pytest.raises(FleetError, match="r3.key: cannot be read"):
        run_fleet(s, tmp_path / "run", show_progress=False, certs=broken)
    done = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run",
                           str(CONFIGS / "paper-4-agents.yaml"), "--secure", "--certs",
                           str(broken), "--out", str(tmp_path / "cli")], cwd=ROOT,
                          capture_output=True, text=True)
    assert done.returncode == 1 and "r3.key: cannot be read" in done.stderr
    assert "BEGIN" not in done.stderr + done.stdout


def test_a_secure_run_equals_fleet_sim_and_no_intruder_gets_a_sample_in_or_out(
        tmp_path, certs) -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=20"])
    rogue = tmp_path / "rogue"
    make_certs(rogue, s.robot_ids, ["local"])      # the same names, another CA
    out = tmp_path / "run"
    intruder: list[subprocess.Popen] = []
    listening: list[str] = []

    def attack(transport, run: str) -> None:
        pids = json.loads((out / "pids.json").read_text())
        # nothing of the fleet listens but the router
        listening.extend(listening_endpoints([pid for name, pid in pids.items()
                                              if name not in ("router", "orchestrator")]))
        router = json.loads((out / "router.json").read_text())["listen"]["endpoints"][0]
        proc = subprocess.Popen(
            [sys.executable, str(ROOT / "tests" / "secure_intruder.py"), "--router", router,
             "--port", router.rsplit(":", 1)[1], "--certs", str(certs), "--rogue", str(rogue),
             "--run", run, "--robots", ",".join(s.robot_ids), "--steps", str(s.steps)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, start_new_session=True)
        intruder.append(proc)
        proc.stdin.write(transport.key.hex() + "\n")
        proc.stdin.close()
        proc.stdin = None
        assert proc.stdout.readline().strip() == "first round sent"

    reports: list[dict] = []

    hold = HoldSwitch(at=200)        # of 800 steps: the run cannot end while it is attacked

    def stop_attack(_transport, _run: str) -> None:
        """A second of attack while the fleet runs (up to step 200, where it is held), then
        the intruder says what it saw (while the router still counts), then the release."""
        time.sleep(1.0)
        (proc,) = intruder
        proc.terminate()
        stdout, _ = proc.communicate(timeout=20)
        reports.append(json.loads(stdout.strip().splitlines()[-1]))
        hold.release()

    try:
        result = run_fleet(s, out, show_progress=False, before_start=attack,
                           after_start=stop_attack, certs=certs, hold=hold)
    finally:
        for proc in intruder:
            if proc.poll() is None:
                os.killpg(proc.pid, 9)
                proc.wait(5)
    (report,) = reports
    _assert_equal_to_sim(s, out)
    assert listening == []
    assert set(report["outsiders"]) == {"no_certificate", "other_ca", "plain_tcp"}
    assert all(v.startswith("refused") for v in report["outsiders"].values()), report
    assert report["received"] == {}            # neither an outsider nor r1's spy got a sample
    run, procs = result.stats["run"], result.stats["processes"]
    assert all(code == 0 for code in result.stats["orchestrator"]["exit_codes"].values())
    sent_by = {row["key"]: row["sent"] for row in result.stats["links"]}
    forged = [keys.state(run, "r2"), keys.command(run, "r2"), keys.control(run)]
    for key in forged + [keys.nemesis(run)]:
        assert report["sent"][key] > 0
    # a forged state or command that arrived would be rejected (its step is out of the run)
    # and a forged stop obeyed (the run would have ended early): the receivers got only what
    # the legitimate sender sent (a receiver's count stops when it sends its statistics)
    for row in result.stats["links"]:
        if row["key"] in forged:
            assert 0 < row["received"] <= sent_by[row["key"]], row
            assert row["rejected"] == 0, row
    assert {n for n, _ in s.neighbours("r2")} | {"world"} <= {
        row["to"] for row in result.stats["links"] if row["key"] in forged[:2]}
    denied = result.stats["routers"]["local"]
    by_key, by_who = denied["by_key"], denied["by_identity"]
    for key in forged + [keys.nemesis(run)]:
        assert by_key[key] == report["sent"][key], (key, by_key)
    # r1's nemesis request never reached the orchestrator: nothing received, nothing refused
    assert keys.nemesis(run) not in result.stats["orchestrator_messages"]["received"]
    assert result.stats["orchestrator"]["nemesis_refused"] == []
    assert by_key["fleet/**"] >= 1 and by_key[keys.sense(run, "r2")] >= 1
    assert by_key[keys.frame(run)] >= 1 and by_key[keys.alive(run, "r2")] >= 1
    assert set(by_who) == {"r1 put ingress", "r1 declare_subscriber ingress",
                           "r1 liveliness_token ingress"}, by_who
    rules = json.loads((out / "access_rules.json5").read_text())
    assert rules["default_permission"] == "deny"
    for log in (out / "logs").iterdir():
        text = log.read_text(errors="replace")
        assert "PRIVATE KEY" not in text and "BEGIN CERTIFICATE" not in text, log
        assert '"rules"' not in text, log
    assert procs["world"]["received"][keys.command(run, "r1")] == sent_by[
        keys.command(run, "r1")]
    assert os.path.exists(out / "stats" / "router-local.json")


def test_the_world_asks_the_nemesis_through_the_access_rules(tmp_path, certs) -> None:
    """In a secure run the world's requests to the nemesis pass the router (its own key, which
    only the orchestrator hears): r2 is killed and restarted at its steps, as `fleet sim`
    does it, and nothing is denied on that key."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", [
        "duration=5", "on_robot_loss.action=continue",
        "process_events=[{action: kill, robot: r2, at: 1}, {action: restart, robot: r2, at: 3}]"])
    result = run_fleet(s, tmp_path / "run", show_progress=False, certs=certs)
    _assert_equal_to_sim(s, tmp_path / "run")
    orchestrator = result.stats["orchestrator"]
    assert [(n["event"], n["step"]) for n in orchestrator["nemesis"]] == [
        ("kill", 40), ("restart", 120)]
    assert orchestrator["nemesis_refused"] == []
    run = result.stats["run"]
    assert result.stats["orchestrator_messages"]["received"][keys.nemesis(run)] == 2
    assert keys.nemesis(run) not in result.stats["routers"]["local"]["by_key"]
