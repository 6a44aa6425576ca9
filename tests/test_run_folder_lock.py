"""One run per run folder: the folder's lock (orchestrator/outputs/folder_lock.py) on its own,
through `RunFolder`, and between commands: a second `fleet run` or `fleet sim` into the folder
of a run under way is refused at once (exit 2, one line naming the first's pid and command
line) and the first run's results are whole; a lock whose holder was SIGKILLed blocks nothing.

Every fleet runs on loopback with free ports picked by the orchestrator and multicast scouting
off (the project's default config), in a session of its own; tests wait on what the runs say
or on files, with timeouts, and kill every process they started."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from conftest import CONFIGS, ROOT, wait_for
from orchestrator.outputs.folder_lock import FolderBusy, FolderLock, lock_path
from orchestrator.outputs.results import OutputError, RunFolder, write_status
from watched_run import WatchedRun

LINE = str(CONFIGS / "paper-3-line.yaml")
HELD_AT = 300
"""The step the first run is held before (of 1800): it is under way, whatever the machine."""
REFUSED_WITHIN_S = 20.0
"""A refused command exits within this (start-up and imports take 1-3 s here; it starts no
process and waits for none)."""

HOLDER = """
import sys, time
from orchestrator.outputs.folder_lock import FolderLock
lock = FolderLock.take(sys.argv[1], "the holder")
print("held", flush=True)
time.sleep(600)
"""
"""A process that takes a lock and keeps it until it is killed."""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:       # a zombie is not a live process
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def _said(path: Path) -> dict | None:
    """What the lock file says (None: no file, or not written yet)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


@contextmanager
def _holder(path: Path) -> Iterator[subprocess.Popen]:
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(path)], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "held\n"
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


def _fleet(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "orchestrator.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _ended(proc: subprocess.Popen, timeout: float) -> tuple[int, str, float]:
    """Its exit code, stderr and how long it took from now; killed (with its group) past
    `timeout`."""
    started = time.monotonic()
    try:
        _, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, stderr = proc.communicate()
        raise AssertionError(f"{proc.args} did not end within {timeout} s: {stderr}") from None
    return proc.returncode, stderr, time.monotonic() - started


@contextmanager
def _held_run(out: Path) -> Iterator[WatchedRun]:
    """`fleet run` of the 3-robot line into `out`, held before step HELD_AT; every process
    it started (its pids.json, in `out` or its staging folder) is killed at the end."""
    run = WatchedRun(subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", LINE, "--out", str(out),
         "--no-recording", "--no-figures", "--hold-at", str(HELD_AT)], cwd=ROOT,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True))
    try:
        assert run.wait_held(90) == HELD_AT
        yield run
    finally:
        run.kill()
        for folder in (out, out.with_name(out.name + ".partial")):
            _kill_pids(folder)


def _kill_pids(folder: Path) -> None:
    try:
        pids = json.loads((folder / "pids.json").read_text())
    except (OSError, ValueError):
        return
    for pid in pids.values():
        if pid != os.getpid() and _alive(pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    wait_for(lambda: not any(_alive(p) for p in pids.values() if p != os.getpid()), 10,
             "the run's processes to be gone")


def _assert_one_whole_run(out: Path, orchestrator: int, engine: str) -> None:
    status = json.loads((out / "status.json").read_text())
    assert status["status"] == "completed" and status["engine"] == engine, status
    assert json.loads((out / "stats.json").read_text())["run"] == status["run"]
    assert json.loads((out / "pids.json").read_text())["orchestrator"] == orchestrator
    history = [json.loads(line) for line in (out / "history.jsonl").read_text().splitlines()]
    assert [e["event"] for e in history].count("processes") == 1, history
    assert not out.with_name(out.name + ".partial").exists()
    assert not lock_path(out).exists()
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name]


# --- the lock on its own ---------------------------------------------------------------------

def test_a_lock_says_who_holds_it_and_is_gone_once_released(tmp_path) -> None:
    path = tmp_path / "run.lock"
    lock = FolderLock.take(path, "fleet run x.yaml --out run")
    assert lock.held
    assert _said(path) == {"pid": os.getpid(), "command": "fleet run x.yaml --out run"}
    with pytest.raises(FolderBusy) as busy:     # another take, even in this process
        FolderLock.take(path)
    assert (busy.value.holder.pid, busy.value.holder.command) == (os.getpid(),
                                                                  "fleet run x.yaml --out run")
    assert f"pid {os.getpid()} (fleet run x.yaml --out run)" in str(busy.value)
    lock.release()
    lock.release()                              # again: nothing
    assert not lock.held and not path.exists()
    again = FolderLock.take(path)               # the command line by default
    assert _said(path)["command"].split()[:1] == [sys.orig_argv[0]]
    del again                                   # dropped: released
    assert not path.exists()
    FolderLock.take(path).release()


def test_a_lock_held_by_another_process_names_it_until_it_is_sigkilled(tmp_path) -> None:
    path = tmp_path / "run.lock"
    with _holder(path) as holder:
        with pytest.raises(FolderBusy) as busy:
            FolderLock.take(path)
        assert (busy.value.holder.pid, busy.value.holder.command) == (holder.pid, "the holder")
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait(10)
    assert _said(path) == {"pid": holder.pid, "command": "the holder"}   # the file stays
    lock = FolderLock.take(path)                # the lock did not
    assert _said(path)["pid"] == os.getpid()
    lock.release()
    assert not path.exists()


def test_a_forked_child_neither_releases_the_lock_nor_keeps_it(tmp_path) -> None:
    path = tmp_path / "run.lock"
    lock = FolderLock.take(path, "parent")
    pid = os.fork()
    if pid == 0:                                # the child: its copy of the descriptor
        lock.release()
        os._exit(0)
    os.waitpid(pid, 0)
    with pytest.raises(FolderBusy):
        FolderLock.take(path)
    assert _said(path) == {"pid": os.getpid(), "command": "parent"}
    lock.release()
    assert not path.exists()


def test_a_lock_file_that_cannot_be_made_is_an_os_error(tmp_path) -> None:
    with pytest.raises(FileNotFoundError):
        FolderLock.take(tmp_path / "missing" / "run.lock")


# --- a run folder ----------------------------------------------------------------------------

def test_a_run_folder_is_held_from_open_to_commit(tmp_path) -> None:
    out = tmp_path / "run"
    first = RunFolder.open(out)
    with pytest.raises(OutputError, match=f"another run is writing this folder: pid "
                                          f"{os.getpid()} ") as refused:
        RunFolder.open(out)
    assert refused.value.before_run and refused.value.path == out
    assert _said(lock_path(out))["pid"] == os.getpid()
    write_status(first.work, "completed", 3, 3, "first")
    assert first.commit(complete=True) == out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]

    staged = RunFolder.open(out)                # a previous run: the new one works beside
    assert staged.staged
    write_status(staged.work, "completed", 3, 3, "second")
    with pytest.raises(OutputError, match="another run is writing this folder"):
        RunFolder.open(out)                     # the staging folder is left alone too
    assert json.loads((staged.work / "status.json").read_text())["reason"] == "second"
    assert staged.commit(complete=True) == out
    assert json.loads((out / "status.json").read_text())["reason"] == "second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_refused_run_folder_leaves_nothing_it_made(tmp_path) -> None:
    """Refused because another process holds it: the folder is not made and the holder's
    lock file is left as it is. Refused for another reason (too little space) under folders
    that did not exist: they and the lock file are gone again."""
    out = tmp_path / "R"
    with _holder(lock_path(out)) as holder:
        with pytest.raises(OutputError, match=f"pid {holder.pid} \\(the holder\\)"):
            RunFolder.open(out)
        assert not out.exists() and _said(lock_path(out))["pid"] == holder.pid
    with pytest.raises(OutputError, match="No space left"):
        RunFolder.open(tmp_path / "new" / "deeper" / "run", needs_bytes=2 ** 62)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R.lock"]     # the killed holder's


# --- between commands ------------------------------------------------------------------------

@pytest.mark.parametrize("previous", [False, True], ids=["new-folder", "folder-with-a-run"])
def test_a_second_run_into_a_folder_in_use_exits_2_naming_the_first(tmp_path,
                                                                    previous) -> None:
    """The tester's case: `fleet run ... --out R` twice. The second (and a `fleet sim` too)
    is refused while the first is under way, whether the first works in R or, R holding a
    finished run, in R.partial; the first, released, completes into R as one whole run."""
    out = tmp_path / "R"
    if previous:
        code, stderr, _ = _ended(_fleet("sim", LINE, "--set", "duration=1", "--out", str(out),
                                        "--quiet", "--no-recording", "--no-figures"), 120)
        assert code == 0, stderr
    before = (out / "status.json").read_bytes() if previous else None
    with _held_run(out) as first:
        work = out.with_name("R.partial") if previous else out
        for command in ("run", "sim"):
            code, stderr, took = _ended(_fleet(command, LINE, "--out", str(out), "--quiet",
                                               "--no-recording", "--no-figures"), 90)
            assert code == 2, stderr
            assert stderr.count("\n") == 1 and "Traceback" not in stderr, stderr
            assert stderr.startswith(f"fleet {command}: error: {out}: another run is writing "
                                     f"this folder: pid {first.proc.pid} ("), stderr
            assert f"--out {out} --no-recording --no-figures --hold-at {HELD_AT})" in stderr
            assert took < REFUSED_WITHIN_S, f"refused after {took:.1f} s"
        if previous:
            assert (out / "status.json").read_bytes() == before
        assert json.loads((work / "pids.json").read_text())["orchestrator"] == first.proc.pid
        first.release()
        assert first.wait(120) == 0, first.stderr()
    _assert_one_whole_run(out, first.proc.pid, "fleet-lockstep")


def test_a_run_whose_holder_was_sigkilled_does_not_block_the_next(tmp_path) -> None:
    """The orchestrator SIGKILLed mid-run (then its processes): its lock file stays, naming
    it; the next `fleet sim` into the folder runs, replaces the killed run's folder and
    removes the file."""
    out = tmp_path / "R"
    with _held_run(out) as first:
        assert _said(lock_path(out))["pid"] == first.proc.pid
        first.proc.send_signal(signal.SIGKILL)
        first.proc.wait(10)
        _kill_pids(out)
    assert _said(lock_path(out))["pid"] == first.proc.pid
    code, stderr, _ = _ended(_fleet("sim", LINE, "--set", "duration=1", "--out", str(out),
                                    "--quiet", "--no-recording", "--no-figures"), 120)
    assert code == 0, stderr
    status = json.loads((out / "status.json").read_text())
    assert status["status"] == "completed" and status["engine"] == "sim", status
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]
