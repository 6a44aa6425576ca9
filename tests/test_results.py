"""Results are never lost or corrupt, and the environment's errors are clear.

Whole-or-nothing files and run folders on their own; then `fleet run` interrupted (SIGINT,
SIGTERM, twice), failed, re-using a folder that holds a run, on an output location that cannot
be used (read-only, a file, under a file, not a run folder) and on a full disk. Every fleet is
started in its own session on loopback, waited for on conditions with timeouts, and checked by
pid to leave nothing behind."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from conftest import CONFIGS, ROOT, wait_for
from engine.metrics import compute_metrics, summary_table
from engine.runner import simulate
from orchestrator.outputs.figures import FIGURES
from orchestrator.outputs.results import (RRD_FOOTER, OutputError, RunFolder, atomic_write,
                                  read_status, write_status)
from protocol.atomic_files import is_temporary_name, remove_leftover_writes
from protocol.scenario.loading import load_scenario

LINE = str(CONFIGS / "paper-3-line.yaml")
HELD_AT = 300
"""The step the runs that a test interrupts or breaks are held before (of 1800)."""
"""45 s of 25 ms steps: 1800 lockstep steps, a few seconds of fleet."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie is not a live process
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False



def _fleet(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    """The command, in a process group of its own: past `timeout` the whole group is killed
    (the world and robots too, which would otherwise keep files open under the test's disk)
    and the test fails with what the command had said."""
    argv = [sys.executable, "-m", "orchestrator.cli", *args]
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        wait_for(lambda: not _group_alive(proc.pid), 10, "the timed-out command's processes")
        raise AssertionError(f"`fleet {' '.join(args)}` did not end within {timeout:g} s; "
                             f"it said: {stderr!r}") from None
    return subprocess.CompletedProcess(argv, proc.returncode, stdout, stderr)


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


@contextmanager
def _started_run(tmp_path: Path, out: Path, *extra: str) -> Iterator[tuple[subprocess.Popen,
                                                                            Path]]:
    """`fleet run` of the 3-robot line into `out`, its stderr in a file; yields once the
    run is held before step HELD_AT (what the test does next meets it mid-run, however fast the
    machine steps). The fleet is killed at the end if it is still there."""
    err_path = tmp_path / f"stderr-{time.monotonic_ns()}.txt"
    with open(err_path, "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "run", LINE, "--out",
                                 str(out), "--no-recording", "--no-figures", "--hold-at",
                                 str(HELD_AT), *extra], cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=err, text=True,
                                start_new_session=True)
    try:
        wait_for(lambda: f"held before step {HELD_AT}" in err_path.read_text()
                  or proc.poll() is not None, 90, f"the run held before step {HELD_AT}")
        assert proc.poll() is None, err_path.read_text()
        yield proc, err_path
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


def _pids_gone(folder: Path) -> None:
    pids = json.loads((folder / "pids.json").read_text())
    assert set(pids) >= {"orchestrator", "world", "r1", "r2", "r3"}
    wait_for(lambda: not any(_alive(p) for p in pids.values()), 5, "every process to exit")


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _assert_nothing_corrupt(root: Path) -> None:
    """Every result file under a final name is whole: .npz loads, .json parses, no empty .png,
    .rrd has its footer."""
    for path in root.rglob("*"):
        if path.is_dir():
            continue
        if path.suffix == ".npz":
            with np.load(path) as data:
                assert all(data[k] is not None for k in data.files), path
        elif path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".png":
            assert path.stat().st_size > 0, path
        elif path.suffix == ".rrd":
            assert path.read_bytes()[-64:].find(RRD_FOOTER) >= 0, path


def _interrupted_at(folder: Path) -> int:
    """The folder of an interrupted run: its status, trajectory, metrics and stats agree."""
    status = json.loads((folder / "status.json").read_text())
    assert status["status"] == "interrupted" and status["steps"] == 1800, status
    k = status["steps_done"]
    assert k == HELD_AT, status
    with np.load(folder / "trajectory.npz") as run:
        assert run["pose"].shape == (k, 3, 3) and run["t"].shape == (k,)
        assert np.all(np.isfinite(run["pose"]))
    assert json.loads((folder / "metrics.json").read_text())["steps"] == k
    stats = json.loads((folder / "stats.json").read_text())
    assert "world" in stats["processes"] and stats["processes"]["world"]["steps"] == k
    return k


# --- files and folders -----------------------------------------------------------------------

def test_atomic_write_leaves_the_previous_file_when_the_writer_fails(tmp_path) -> None:
    path = tmp_path / "metrics.json"
    path.write_text("old")

    def half_then_fail(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))

    with pytest.raises(OSError) as caught:
        atomic_write(path, half_then_fail)
    assert caught.value.filename == str(path) and caught.value.errno == errno.ENOSPC
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]
    atomic_write(path, lambda tmp: tmp.write_text("new"))
    assert path.read_text() == "new" and len(list(tmp_path.iterdir())) == 1


def _short_run() -> tuple[object, dict[str, np.ndarray], object]:
    s = load_scenario(LINE, ["duration=1"])
    trajectory = simulate(s)
    return s, trajectory.arrays(), trajectory


def test_a_run_folder_is_measured_while_its_trajectory_is_written(tmp_path,
                                                                  monkeypatch) -> None:
    """`write_run` computes the metrics while the trajectory goes to disk: the write below
    finishes only once the metrics have started (one after the other, it would wait for good;
    it gives up after 20 s). Its error is then raised, naming trajectory.npz, after the metrics
    were written; nothing is left under a temporary name."""
    import threading
    from orchestrator.outputs import results
    s, arrays, trajectory = _short_run()
    measuring = threading.Event()
    real_write = results.write_npz

    def write_when_measured(path: Path, given: dict[str, np.ndarray]) -> Path:
        assert measuring.wait(20), "the metrics waited for the trajectory's write"

        def full(tmp: Path) -> None:
            real_write(tmp, given)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))
        return atomic_write(path, full)

    def measure() -> dict:
        measuring.set()
        return compute_metrics(s, arrays, trajectory.wall_s)

    monkeypatch.setattr(results, "write_npz", write_when_measured)
    with pytest.raises(OSError) as caught:
        results.write_run(tmp_path, s, arrays, measure)
    assert caught.value.errno == errno.ENOSPC
    assert caught.value.filename == str(tmp_path / "trajectory.npz")
    assert json.loads((tmp_path / "metrics.json").read_text())["steps"] == len(arrays["t"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json", "scenario.yaml"]


def test_a_run_folder_whose_metrics_fail_still_has_its_whole_trajectory(tmp_path) -> None:
    """The metrics' error is raised once the trajectory's write has ended: the file is whole
    (no thread is left writing it) and no metrics.json is written."""
    from orchestrator.outputs import results
    s, arrays, _ = _short_run()

    def broken() -> dict:
        raise ValueError("no metrics")

    with pytest.raises(ValueError, match="no metrics"):
        results.write_run(tmp_path, s, arrays, broken)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scenario.yaml", "trajectory.npz"]
    with zipfile.ZipFile(tmp_path / "trajectory.npz") as z:
        assert z.testzip() is None
    with np.load(tmp_path / "trajectory.npz") as saved:
        assert np.array_equal(saved["pose"], arrays["pose"])


def test_a_write_killed_midway_leaves_a_temporary_file_that_is_removed_afterwards(
        tmp_path) -> None:
    """SIGKILL skips atomic_write's own cleanup: the half file stays under its temporary name
    (never the final one) until the orchestrator, once every writer has stopped, removes it."""
    (tmp_path / "trajectory.npz").write_bytes(b"previous")
    (tmp_path / ".keep").write_text("not a temporary name")
    writer = subprocess.Popen(
        [sys.executable, "-c", (
            "import sys, time\n"
            "from protocol.atomic_files import atomic_write\n"
            "def half(tmp):\n"
            "    tmp.write_bytes(b'PK half')\n"
            "    print('half', flush=True)\n"
            "    time.sleep(600)\n"
            f"atomic_write({str(tmp_path / 'trajectory.npz')!r}, half)\n")],
        cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline() == "half\n"
    finally:
        writer.kill()
        writer.wait(10)
    left = [p.name for p in tmp_path.iterdir() if is_temporary_name(p.name)]
    assert len(left) == 1 and left[0].endswith(".npz"), left
    assert remove_leftover_writes(tmp_path) == [tmp_path / left[0]]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".keep", "trajectory.npz"]
    assert (tmp_path / "trajectory.npz").read_bytes() == b"previous"


def test_a_run_folder_is_replaced_only_when_the_new_run_is_complete(tmp_path) -> None:
    out = tmp_path / "run"
    first = RunFolder.open(out)
    assert first.work == out                          # nothing to protect: work in place
    write_status(out, "completed", 3, 3)
    assert first.commit(complete=True) == out         # and gives the folder up
    second = RunFolder.open(out)
    assert second.work == tmp_path / "run.partial"
    write_status(second.work, "interrupted", 1, 3)
    assert second.commit(complete=False) == second.work
    assert json.loads((out / "status.json").read_text())["status"] == "completed"
    third = RunFolder.open(out)                       # the earlier partial run is replaced
    assert not (third.work / "status.json").exists()
    write_status(third.work, "completed", 3, 3, "again")
    assert third.commit(complete=True) == out
    assert json.loads((out / "status.json").read_text())["reason"] == "again"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_symlinked_run_folder_stays_a_link_to_the_new_run(tmp_path) -> None:
    """`--out` a link to a folder elsewhere: each run lands in the folder it points to, the
    link is left as it is, and nothing is left beside either."""
    target = tmp_path / "disk" / "runs-of-mine"
    target.mkdir(parents=True)
    link = tmp_path / "out"
    link.symlink_to(target)
    for reason in ("first", "second"):
        folder = RunFolder.open(link)
        write_status(folder.work, "completed", 3, 3, reason)
        folder.commit(complete=True)
        assert link.is_symlink() and os.readlink(link) == str(target)
        assert json.loads((link / "status.json").read_text())["reason"] == reason
    assert sorted(p.name for p in tmp_path.iterdir()) == ["disk", "out"]
    assert sorted(p.name for p in target.parent.iterdir()) == ["runs-of-mine"]
    dangling = tmp_path / "nowhere"
    dangling.symlink_to(tmp_path / "not-yet")
    RunFolder.open(dangling)
    assert (tmp_path / "not-yet").is_dir() and dangling.is_symlink()


def test_a_folder_that_is_not_a_run_folder_is_refused_and_left_alone(tmp_path) -> None:
    (tmp_path / "hidden").mkdir()
    (tmp_path / "hidden" / ".git").mkdir()      # hidden entries are the user's too
    with pytest.raises(OutputError, match="not a run folder"):
        RunFolder.open(tmp_path / "hidden")
    assert (tmp_path / "hidden" / ".git").is_dir()
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="not empty and not a run folder.*notes.txt") as caught:
        RunFolder.open(tmp_path)
    assert caught.value.before_run
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hidden", "notes.txt"]
    result = _fleet("sim", LINE, "--set", "duration=1", "--out", str(tmp_path), "--quiet")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip() == f"fleet sim: error: {tmp_path}: is not empty and not a run " \
                                    f"folder (it holds hidden, notes.txt); give a new or empty folder"


def test_metrics_of_a_run_with_few_or_no_steps() -> None:
    s = load_scenario(LINE, ["duration=1"])
    arrays = simulate(s).arrays()
    for rows in (0, 1, 2):
        cut = {k: (v if k == "robots" else v[:rows]) for k, v in arrays.items()}
        m = compute_metrics(s, cut, 0.5)
        assert m["steps"] == rows and m["collisions"] == 0
        assert (m["final_virtual_centre"] is None) == (rows == 0)
        assert (m["min_clearance"] is None) == (rows == 0)
        if rows < 2:
            assert m["max_dv"] == 0.0 and m["velocity_jumps"] == 0
        assert summary_table(m)
    whole = compute_metrics(s, arrays, 0.5)
    two = compute_metrics(s, {k: (v if k == "robots" else v[:2]) for k, v in arrays.items()},
                          0.5)
    np.testing.assert_allclose(two["min_clearance"], arrays["clearance"][:2].min())
    assert whole["steps"] == s.steps


def test_a_process_survives_a_log_on_a_full_disk() -> None:
    """/dev/full fails every write with ENOSPC: the shell's streams count the failures and the
    process goes on to its normal exit."""
    code = ("from protocol.shell import failed_log_writes, protect_output\n"
            "protect_output()\n"
            "for _ in range(3):\n"
            "    print('a line the log cannot take', flush=True)\n"
            "import sys\n"
            "print('and stderr', file=sys.stderr, flush=True)\n"
            "assert failed_log_writes() >= 4\n"
            "open('/dev/null', 'w').write(str(failed_log_writes()))\n")
    with open("/dev/full", "w") as full:
        result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, stdout=full,
                                stderr=full, timeout=60, env={**os.environ,
                                                              "PYTHONPATH": str(ROOT)})
    assert result.returncode == 0
    with open("/dev/full", "w") as full:       # without it, the same process fails
        bare = subprocess.run([sys.executable, "-c", "print('x', flush=True)"], stdout=full,
                              stderr=full, timeout=60)
    assert bare.returncode != 0


# --- interrupted and failed runs -------------------------------------------------------------

@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupted_run_saves_the_steps_it_ran(tmp_path, sig) -> None:
    out = tmp_path / "run"
    with _started_run(tmp_path, out) as (proc, err_path):
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 130
    stderr = err_path.read_text()
    k = _interrupted_at(out)
    assert f"interrupted; every process was stopped; saved {k} of 1800 steps (interrupted) " \
           f"in {out}\n" in stderr
    assert "Traceback" not in stderr
    assert json.loads((out / "status.json").read_text())["reason"] == \
        f"interrupted by {sig.name}"
    _pids_gone(out)
    _assert_nothing_corrupt(out)


def test_an_interrupted_rerun_keeps_the_previous_run_and_its_folder_can_be_reported(
        tmp_path) -> None:
    out = tmp_path / "run"
    previous = _fleet("sim", LINE, "--set", "duration=1", "--out", str(out), "--quiet")
    assert previous.returncode == 0, previous.stderr
    before = _digest(out)
    with _started_run(tmp_path, out) as (proc, err_path):
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 130
    partial = tmp_path / "run.partial"
    k = _interrupted_at(partial)
    assert f"saved {k} of 1800 steps (interrupted) in {partial} (the previous run in {out} " \
           f"is kept)" in err_path.read_text()
    assert _digest(out) == before                          # the previous run, untouched
    assert json.loads((out / "status.json").read_text())["status"] == "completed"
    _pids_gone(partial)

    report = _fleet("report", str(partial))
    assert report.returncode == 0, report.stderr
    pngs = sorted((partial / "figures").glob("*.png"))
    assert len(pngs) == len(FIGURES) and all(p.stat().st_size > 0 for p in pngs)
    assert sorted(report.stdout.split()) == [str(p) for p in pngs]
    saved = tmp_path / "partial.rrd"
    replay = _fleet("replay", str(partial), "--save", str(saved))
    assert replay.returncode == 0, replay.stderr
    assert RRD_FOOTER in saved.read_bytes()[-64:]
    _assert_nothing_corrupt(tmp_path)


def test_a_second_interrupt_gets_out_at_once_and_leaves_no_process(tmp_path) -> None:
    out = tmp_path / "run"
    with _started_run(tmp_path, out) as (proc, err_path):
        proc.send_signal(signal.SIGINT)
        # the second once the orchestrator says the first one's stop is under way (the
        # processes take at least their Zenoh sessions' close to leave, far longer than
        # this test takes to answer)
        wait_for(lambda: "stopping every process" in err_path.read_text(), 10,
                 "the first interrupt's stop", poll=0.002)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 130
        took = time.monotonic() - sent
    assert took < 1.5 + 0.5, took           # SIGKILL and reaping, with 0.5 s slack
    stderr = err_path.read_text()
    assert "interrupted again; every process was killed at once" in stderr, stderr
    assert "Traceback" not in stderr
    _pids_gone(out)
    _assert_nothing_corrupt(out)


def test_a_failed_run_writes_its_status_stats_and_metrics(tmp_path) -> None:
    """A robot killed from outside under the default policy (abort) ends the run; the error
    names it, and the run's folder says what happened up to then."""
    out = tmp_path / "run"
    with _started_run(tmp_path, out) as (proc, err_path):
        os.kill(json.loads((out / "pids.json").read_text())["r2"], signal.SIGKILL)
        assert proc.wait(timeout=30) == 1
    stderr = err_path.read_text()
    assert "robot r2" in stderr and "SIGKILL" in stderr, stderr
    status = json.loads((out / "status.json").read_text())
    assert status["status"] == "failed" and "r2" in status["reason"], status
    k = status["steps_done"]
    assert k == HELD_AT
    assert f"saved {k} of 1800 steps (failed) in {out}" in stderr
    with np.load(out / "trajectory.npz") as run:
        assert run["t"].shape == (k,)
    assert json.loads((out / "metrics.json").read_text())["steps"] == k
    stats = json.loads((out / "stats.json").read_text())
    assert stats["orchestrator"]["exit_codes"]["r2"] == -signal.SIGKILL
    assert "world" in stats["processes"]
    _pids_gone(out)
    _assert_nothing_corrupt(out)


# --- the output location ---------------------------------------------------------------------

@contextmanager
def _tmpfs(where: Path, *options: str) -> Iterator[Path]:
    where.mkdir()
    try:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(options), "tmpfs",
                                  str(where)], capture_output=True, text=True, timeout=30)
    except FileNotFoundError:
        pytest.skip("no mount command here: a tmpfs is needed for this test")
    if mounted.returncode != 0:
        pytest.skip(f"mounting a tmpfs is not permitted here ({mounted.stderr.strip()}): "
                    "it is needed for this test")
    try:
        yield where
    finally:       # busy while a killed run's last processes are still leaving
        wait_for(lambda: subprocess.run(["umount", str(where)], capture_output=True,
                                        timeout=30).returncode == 0, 15,
                 f"the test's disk {where} to unmount", poll=0.2)


@pytest.mark.parametrize("command", ["run", "sim"])
@pytest.mark.parametrize("where", ["read-only", "a file", "under a file"])
def test_an_output_location_that_cannot_be_used_is_one_line_with_exit_code_2(
        tmp_path, command, where) -> None:
    with _tmpfs(tmp_path / "ro", "size=200k", "ro") if where == "read-only" else \
            _nothing():
        out, reason = {
            "read-only": (tmp_path / "ro" / "run", os.strerror(errno.EROFS)),
            "a file": (tmp_path / "file", os.strerror(errno.ENOTDIR)),
            "under a file": (tmp_path / "file" / "run", os.strerror(errno.ENOTDIR)),
        }[where]
        (tmp_path / "file").write_text("not a folder")
        result = _fleet(command, LINE, "--set", "duration=1", "--out", str(out), "--quiet")
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert result.stderr.startswith(f"fleet {command}: error: {out}: {reason}"), result.stderr
    assert (tmp_path / "file").read_text() == "not a folder"


@contextmanager
def _nothing() -> Iterator[None]:
    yield None


def test_a_full_disk_is_one_line_naming_the_file_and_nothing_is_corrupt(tmp_path) -> None:
    """A 200 KB disk: the previous run (a short `fleet sim`) fits, the new run's trajectory
    fits, its recording does not. The error names the file; everything under a final name is
    whole; the previous run is intact. A run whose trajectory alone cannot fit is refused
    before it starts."""
    with _tmpfs(tmp_path / "disk", "size=200k") as disk:
        out = disk / "run"
        previous = _fleet("sim", LINE, "--set", "duration=1", "--out", str(out), "--quiet",
                          "--no-recording", "--no-figures")
        assert previous.returncode == 0, previous.stderr
        before = _digest(out)
        result = _fleet("run", LINE, "--set", "duration=3", "--out", str(out), "--quiet")
        assert result.returncode == 1, result.stderr
        assert "Traceback" not in result.stderr
        lines = result.stderr.splitlines()
        partial = disk / "run.partial"
        assert lines[0] == f"fleet run: error: {partial / 'recording.rrd'}: " \
                           f"{os.strerror(errno.ENOSPC)}", result.stderr
        assert lines[1] == f"fleet run: saved 120 of 120 steps (failed) in {partial} (the " \
                           f"previous run in {out} is kept); not saved: recording.rrd"
        assert len(lines) == 2, result.stderr
        status = json.loads((partial / "status.json").read_text())
        assert status["status"] == "failed" and "No space left on device" in status["reason"]
        assert _digest(out) == before
        _assert_nothing_corrupt(disk)
        assert not [p for p in disk.rglob(".*")], "temporary files left behind"
        _pids_gone(partial)

        too_long = _fleet("run", LINE, "--out", str(out), "--quiet")
        assert too_long.returncode == 2 and too_long.stderr.count("\n") == 1
        assert too_long.stderr.startswith(f"fleet run: error: {out}: "
                                          f"{os.strerror(errno.ENOSPC)} ("), too_long.stderr
        assert _digest(out) == before


@pytest.mark.parametrize("command, sizes_kb", [
    ("sim", [300, 1200, 1800, 3000, 5000]), ("run", [300, 1200, 2500, 5000])])
def test_a_disk_that_fills_up_ends_the_command_in_bounded_time(tmp_path, command,
                                                               sizes_kb) -> None:
    """The 4-agent case for 40 s (its trajectory needs 0.8 MB) into disks of 0.3-5 MB: too
    small for the trajectory (refused before it starts, exit 2), for the recording (where
    Rerun's file sink hung the command for good and ignored Ctrl-C), for the figures, or big
    enough. Each ends, with one line naming the file, no traceback, a status.json where it
    could be written, and nothing corrupt under a final name. "Ends": within 120 s, which a
    hang never does and a run of a few seconds does on a slow, busy machine too (a bound of
    30 s once ran out in a CI run of two workers)."""
    for size in sizes_kb:
        with _tmpfs(tmp_path / f"disk-{size}", f"size={size}k") as disk:
            out = disk / "run"
            done = _fleet(command, str(CONFIGS / "paper-4-agents.yaml"), "--set",
                          "duration=40", "--out", str(out), "--quiet", timeout=120)
            assert "Traceback" not in done.stderr, (size, done.stderr)
            status = read_status(out)
            if done.returncode == 0:
                assert status["status"] == "completed", (size, status)
            else:
                assert done.returncode in (1, 2), (size, done.returncode, done.stderr)
                first = done.stderr.splitlines()[0]        # the file, and why
                assert first.startswith(f"fleet {command}: error: ") and str(out) in first \
                    and os.strerror(errno.ENOSPC) in first, (size, done.stderr)
                assert done.returncode == 2 or status["status"] == "failed", (size, status)
            _assert_nothing_corrupt(disk)
            if command == "run" and done.returncode != 2:      # 2: nothing was started
                _pids_gone(out)


def test_the_world_saves_a_whole_trajectory_or_says_why_not(tmp_path) -> None:
    from world.process import save_trajectory
    arrays = {"t": np.arange(5.0), "pose": np.zeros((5, 3, 3))}
    assert save_trajectory(tmp_path, arrays) is None
    with zipfile.ZipFile(tmp_path / "trajectory.npz") as z:
        assert z.testzip() is None
    assert [p.name for p in tmp_path.iterdir()] == ["trajectory.npz"]
    (tmp_path / "file").write_text("")
    problem = save_trajectory(tmp_path / "file", arrays)
    assert problem is not None
    assert problem.startswith(f"could not write {tmp_path / 'file' / 'trajectory.npz'}: ")


def test_the_figure_child_draws_what_this_process_would_and_is_stopped_when_discarded(
        tmp_path) -> None:
    """In a process of its own: a fork is refused where other threads run (as in this one)."""
    script = tmp_path / "draw.py"
    script.write_text(
        "import os, sys, threading\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "from engine.runner import simulate\n"
        "from orchestrator.outputs.figures import render_figures\n"
        "from orchestrator.outputs.results import FigureDrawer\n"
        "from protocol.scenario.loading import load_scenario\n"
        f"s = load_scenario({str(LINE)!r}, ['duration=3'])\n"
        "arrays = simulate(s).arrays()\n"
        "drawer = FigureDrawer.start()\n"
        "drawer.draw(s, arrays)\n"
        "assert drawer.result() == render_figures(s, arrays), 'figures differ'\n"
        "assert drawer.result() is None                      # already waited for\n"
        "again = FigureDrawer.start()\n"
        "again.draw(s, arrays)\n"
        "again.discard()                                     # killed mid-drawing, waited for\n"
        "assert again.reaped and again.result() is None\n"
        "try:\n"
        "    os.waitpid(again.pid, os.WNOHANG)\n"
        "    raise AssertionError('the child was not waited for')\n"
        "except ChildProcessError:\n"
        "    pass\n"
        "threading.Thread(target=lambda: None).start()\n"
        "busy = threading.Thread(target=threading.Event().wait, daemon=True)\n"
        "busy.start()\n"
        "assert FigureDrawer.start() is None, 'forked beside another thread'\n"
        "print('ok')\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_the_figure_child_dies_with_its_parent(tmp_path) -> None:
    """A fleet sim killed outright (SIGKILL, or out of memory) leaves no figure child drawing."""
    script = tmp_path / "parent.py"
    script.write_text(       # the child's drawing never ends: only its parent's end stops it
        "import os, sys, time\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "import numpy as np\n"
        "import orchestrator.outputs.figures as figures\n"
        "figures.render_figures = lambda *run: time.sleep(3600)\n"
        "from orchestrator.outputs.results import FigureDrawer\n"
        "drawer = FigureDrawer.start()\n"
        "drawer.draw(None, {'t': np.zeros(3)})\n"
        "print(drawer.pid, flush=True)\n"
        "time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    parent.kill()
    parent.wait(10)

    def gone() -> bool:
        try:
            state = Path(f"/proc/{child}/stat").read_text().split()[2]
        except FileNotFoundError:
            return True
        return state == "Z"
    try:
        wait_for(gone, 10, "the figure child's end")
    finally:
        try:
            os.kill(child, signal.SIGKILL)
        except ProcessLookupError:
            pass
