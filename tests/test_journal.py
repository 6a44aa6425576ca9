"""The world's trajectory journal (`protocol.journal`): chunks appended, read back whole up to
the first one cut short or damaged, and a world killed mid-run keeps all but its last chunk
(exactly the steps before a hold, which writes one), in lockstep and realtime, on this machine
and on a host."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

from conftest import CONFIGS, ROOT
from engine.runner import simulate
from protocol.journal import JOURNAL_FILE, JournalWriter, read_journal, recover_trajectory
from protocol.rules.trajectory import ROW_KEYS
from protocol.scenario.loading import load_scenario
from watched_run import WatchedRun


class _Rows:
    """A recorder's view: `rows` and an array per row key, filled with distinct values."""

    def __init__(self, steps: int, n: int) -> None:
        self.rows = 0
        rng = np.random.default_rng(3)
        shapes = {"pose": (n, 3), "alpha": (n, 2), "alpha_v": (n, 2), "alpha_dot": (n, 2),
                  "cmd": (n, 2), "cmd_applied": (n, 2), "h": (n,), "clearance": (n,),
                  "reference": (2,), "exact_rounds": (), "live": (n,)}
        for key in ROW_KEYS:
            value = rng.normal(size=(steps, *shapes[key]))
            if key == "exact_rounds":
                value = rng.integers(1, 5, size=steps)
            elif key == "live":
                value = value > 0
            setattr(self, key, value)


def test_a_journal_reads_back_its_whole_chunks_and_stops_at_a_damaged_one(tmp_path) -> None:
    rows = _Rows(100, 3)
    journal = JournalWriter(tmp_path, ["a", "b", "c"], 0.05, chunk_wall_s=3600)
    ends = [7, 30, 31, 80]
    for end in ends:
        rows.rows = end
        journal.append(rows)
    journal.close()
    whole = read_journal(tmp_path / JOURNAL_FILE)
    assert whole["t"].shape == (80,) and np.allclose(whole["t"], np.arange(80) * 0.05)
    assert list(whole["robots"]) == ["a", "b", "c"]
    for key in ROW_KEYS:
        assert np.array_equal(whole[key], getattr(rows, key)[:80]), key
    data = (tmp_path / JOURNAL_FILE).read_bytes()
    records, at = [], 0                  # where each record ends
    while at < len(data):
        at += 8 + int.from_bytes(data[at:at + 8], "big") + 4
        records.append(at)
    assert len(records) == 1 + len(ends)
    for cut in (records[1] + 5, records[2] - 1, records[3] + 20, len(data) - 1):
        (tmp_path / "cut.journal").write_bytes(data[:cut])
        kept = read_journal(tmp_path / "cut.journal")
        whole_chunks = sum(1 for r in records[1:] if r <= cut)
        assert kept["t"].shape[0] == ends[whole_chunks - 1], cut
    damaged = bytearray(data)
    damaged[records[2] + 40] ^= 0x01                 # inside the third chunk
    (tmp_path / "damaged.journal").write_bytes(bytes(damaged))
    assert read_journal(tmp_path / "damaged.journal")["t"].shape[0] == 30
    (tmp_path / "header-only.journal").write_bytes(data[:records[0]])
    assert read_journal(tmp_path / "header-only.journal") is None
    assert recover_trajectory(tmp_path, ["a", "b", "c"], 0.05) == 80      # the whole journal
    assert (tmp_path / "trajectory.npz").exists() and not (tmp_path / JOURNAL_FILE).exists()
    with np.load(tmp_path / "trajectory.npz") as saved:
        assert np.array_equal(saved["pose"], rows.pose[:80])
    os.replace(tmp_path / "damaged.journal", tmp_path / JOURNAL_FILE)
    assert recover_trajectory(tmp_path, ["a", "b", "c"], 0.05) is None   # a trajectory is there
    assert not (tmp_path / JOURNAL_FILE).exists()           # and the stale journal is gone
    with np.load(tmp_path / "trajectory.npz") as saved:
        assert saved["pose"].shape[0] == 80
    (tmp_path / "trajectory.npz").unlink()
    os.replace(tmp_path / "header-only.journal", tmp_path / JOURNAL_FILE)
    assert recover_trajectory(tmp_path, ["a", "b", "c"], 0.05) is None   # no step in it
    assert not (tmp_path / JOURNAL_FILE).exists()
    journal = JournalWriter(tmp_path, ["x", "y", "z"], 0.05, chunk_wall_s=3600)
    journal.append(rows)
    journal.close()
    assert recover_trajectory(tmp_path, ["a", "b", "c"], 0.05) is None   # another fleet's
    assert not (tmp_path / "trajectory.npz").exists()


def _fleet_run(out: Path, *extra: str) -> WatchedRun:
    return WatchedRun(subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", str(CONFIGS / "paper-4-agents.yaml"),
         "--out", str(out), "--no-recording", "--no-figures", *extra], cwd=ROOT,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True))


def test_a_world_killed_mid_run_keeps_every_step_before_its_hold(tmp_path) -> None:
    """Lockstep, held before step 3000 of 8000 (the hold writes a chunk): the world is
    SIGKILLed; the run folder has exactly those 3000 steps, equal to `fleet sim`'s, and
    status.json says they came from the journal."""
    out = tmp_path / "run"
    run = _fleet_run(out, "--quiet", "--hold-at", "3000")
    try:
        assert run.wait_held(60) == 3000
        os.kill(json.loads((out / "pids.json").read_text())["world"], signal.SIGKILL)
        code = run.wait(60)
    finally:
        run.kill()
    assert code == 1, run.stderr()
    assert "the world ended without saving its trajectory: 3000 steps recovered from its " \
           "journal" in run.stderr()
    status = json.loads((out / "status.json").read_text())
    assert (status["status"], status["steps_done"], status["recovered_from_journal"]) == (
        "failed", 3000, 3000)
    reference = simulate(load_scenario(CONFIGS / "paper-4-agents.yaml")).arrays()
    with np.load(out / "trajectory.npz") as saved:
        for key in ("t", *ROW_KEYS):
            assert np.array_equal(saved[key], reference[key][:3000]), key
    assert json.loads((out / "metrics.json").read_text())["steps"] == 3000
    assert not (out / JOURNAL_FILE).exists()


def test_a_realtime_world_killed_mid_run_keeps_its_chunks(tmp_path) -> None:
    """Realtime (its clock is the wall's): the world is killed once it has run 3 s, so at least
    two chunks (one a second) are in its journal; what comes back is a prefix of the run, no
    longer than what the world had done."""
    out = tmp_path / "run"
    run = _fleet_run(out, "--realtime", "--set", "duration=30")
    try:
        run.wait_for_line(r"^\s+(1[2-9]\d|[2-9]\d\d|\d{4,})/1200 steps ",
                          "120 steps (3 s) done", 120)
        os.kill(json.loads((out / "pids.json").read_text())["world"], signal.SIGKILL)
        code = run.wait(60)
    finally:
        run.kill()
    assert code == 1, run.stderr()
    status = json.loads((out / "status.json").read_text())
    assert status["recovered_from_journal"] == status["steps_done"] >= 40, status
    with np.load(out / "trajectory.npz") as saved:
        assert saved["pose"].shape[0] == status["steps_done"] < 1200
        assert np.all(np.isfinite(saved["pose"])) and np.any(saved["pose"][-1] != 0)


def test_a_world_killed_on_a_host_keeps_its_steps_too(tmp_path) -> None:
    """The world on a `fleet host` daemon (loopback): the orchestrator fetches its journal
    from the host and rebuilds the trajectory."""
    from test_hosts import LoopbackHosts, six_robots
    config = six_robots(tmp_path, duration=30.0, placement={"world": "h2"})
    hosts = LoopbackHosts(tmp_path)
    try:
        run = WatchedRun(subprocess.Popen(
            [sys.executable, "-m", "orchestrator.cli", "run", str(config), "--out",
             str(tmp_path / "run"), "--quiet", "--no-recording", "--no-figures", "--insecure",
             "--hosts", ",".join(hosts.names), "--listen", hosts.orchestrator, "--hold-at",
             "200", *[a for e in hosts.endpoints.values() for a in ("--connect", e)]],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            start_new_session=True))
        try:
            assert run.wait_held(60) == 200
            log = (tmp_path / "h2.log").read_text()
            world_pid = int(log.split("started world (pid ", 1)[1].split(")", 1)[0])
            os.kill(world_pid, signal.SIGKILL)
            code = run.wait(60)
        finally:
            run.kill()
    finally:
        codes = hosts.close()
    assert codes == {"h1": 0, "h2": 0}
    assert code == 1, run.stderr()
    status = json.loads((tmp_path / "run" / "status.json").read_text())
    assert (status["steps_done"], status["recovered_from_journal"]) == (200, 200), status
    reference = simulate(load_scenario(config)).arrays()
    with np.load(tmp_path / "run" / "trajectory.npz") as saved:
        assert np.array_equal(saved["pose"], reference["pose"][:200])
