"""One run per run folder: an OS lock that a run holds on its folder for its whole life.

Two runs into one `--out` each decided from what the folder held at their start whether to
work in it or in the staging folder beside it, then wrote, renamed and replaced on top of each
other: one run's results were lost, the other's status named a staging folder that the first
had renamed away, and the folder held files of both. A run therefore takes an exclusive
`flock` on a lock file beside its folder (`<out>.lock`) before it looks at the folder, and
holds it until its results are in place: through the staging folder and the final swap. Beside
the folder, not in it, because the swap renames the folder (and whatever is in it) away; a
second run asks for the same lock, finds it taken, and is refused at once, naming the holder.

* The lock is the kernel's, not the file's: it goes when its process ends, however it ends
  (SIGKILL, a crash), so a lock file left behind by a killed run blocks nothing.
* The holder writes its pid and command line into the file (JSON), so that a refused run can
  say who has the folder.
* The holder removes the file as it releases. A run that opened the file before that and gets
  the lock after it holds a file no longer at that name; it checks, and starts again.
* Only the process that took the lock releases it (explicitly, when the lock is dropped, or
  at exit): a forked child that inherited the descriptor never does, and ending it does not
  release the lock either, since the parent's descriptor is still open.
"""

from __future__ import annotations

import fcntl
import json
import os
import shlex
import sys
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

LOCK_SUFFIX = ".lock"

HOLDER_WAIT_S = 1.0
"""How long a refused run waits for the holder's pid to be in the file (the holder writes it
just after taking the lock) before it says the holder is unknown."""


def lock_path(folder: str | Path) -> Path:
    """The lock file of a run folder: `<folder>.lock`, beside it."""
    folder = Path(os.path.abspath(folder))
    return folder.with_name(folder.name + LOCK_SUFFIX)


@dataclass(frozen=True)
class Holder:
    """Who holds a lock: the pid and command line it wrote (None: not written yet)."""

    pid: int | None
    command: str

    def describe(self) -> str:
        if self.pid is None:
            return "a process that has not said who it is yet"
        command = self.command.replace("\n", "\\n")      # said on one line
        return f"pid {self.pid} ({command})" if command else f"pid {self.pid}"


class FolderBusy(Exception):
    """The lock is held by another process (or by another lock of this process)."""

    def __init__(self, path: Path, holder: Holder) -> None:
        super().__init__(f"{path}: locked by {holder.describe()}")
        self.path = path
        self.holder = holder


class FolderLock:
    """An exclusive lock on `path`, held from `take` until `release` (or until the object is
    dropped, or the process ends)."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path = path
        self._release = weakref.finalize(self, _release, path, fd, os.getpid())

    @classmethod
    def take(cls, path: str | Path, command: str | None = None) -> FolderLock:
        """The lock, at once, with this process's pid and `command` (default: its command
        line) written into the file; FolderBusy if another holds it, OSError if the file
        cannot be made (a read-only or missing folder)."""
        path = Path(path)
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _wait_for_holder(fd)
                os.close(fd)
                raise FolderBusy(path, holder) from None
            except BaseException:
                os.close(fd)
                raise
            if _names(path, fd):
                break
            os.close(fd)            # its holder removed it as it released: the new one
        try:
            said = json.dumps({"pid": os.getpid(), "command": _command_line()
                               if command is None else command}) + "\n"
            os.ftruncate(fd, 0)
            os.pwrite(fd, said.encode(), 0)
        except BaseException:
            _release(path, fd, os.getpid())
            raise
        return cls(path, fd)

    @property
    def held(self) -> bool:
        return self._release.alive

    def release(self) -> None:
        """Remove the file and give the lock up (again: nothing)."""
        self._release()


def _release(path: Path, fd: int, taker: int) -> None:
    if os.getpid() != taker:        # a forked child's copy: the lock is its parent's
        return
    try:
        if _names(path, fd):
            os.unlink(path)         # before the unlock: a waiter then sees a stale name
    except OSError:
        pass
    try:
        fcntl.flock(fd, fcntl.LOCK_UN)   # for every copy of the descriptor, forked ones too
    finally:
        os.close(fd)


def _names(path: Path, fd: int) -> bool:
    """`path` is still the file open as `fd`."""
    try:
        named = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(fd)
    return (named.st_dev, named.st_ino) == (held.st_dev, held.st_ino)


def _read_holder(fd: int) -> Holder | None:
    try:
        said = json.loads(os.pread(fd, 65536, 0))
        return Holder(int(said["pid"]), str(said.get("command", "")))
    except (OSError, ValueError, TypeError, KeyError):
        return None


def _wait_for_holder(fd: int) -> Holder:
    deadline = time.monotonic() + HOLDER_WAIT_S
    while (holder := _read_holder(fd)) is None and time.monotonic() < deadline:
        time.sleep(0.01)
    return holder or Holder(None, "")


def _command_line() -> str:
    return shlex.join(getattr(sys, "orig_argv", sys.argv))
