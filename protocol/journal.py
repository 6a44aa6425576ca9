"""The world's trajectory journal: the steps done so far, appended to a file in chunks, so that
a world process that dies (SIGKILL, a crash) leaves all but its last chunk behind.

The world holds the trajectory in memory and writes `trajectory.npz` whole at its end; beside
it, every second or so of stepping (and whenever the run is held), it appends the rows since
the last chunk to `trajectory.journal`, and removes the journal once the .npz is written. The
orchestrator, finding a journal without a trajectory at the end of a run (fetched from the
world's host for a world on another machine), rebuilds the .npz from it.

The journal is flushed to the file as it goes (it survives the process, not a crash of its
machine: nothing is synced to the disk), and it is in the world's folder: a world lost with
its host takes its journal with it.

The file: a header record, then one record per chunk. A record is its length (8 bytes,
big-endian), its body, and the CRC-32 of the body (4 bytes); the header's body is JSON
(`version`, `robots`, `dt`), a chunk's an .npz of the `protocol.rules.trajectory` row arrays of
steps [`first`, `first` + rows). A record cut short or failing its CRC ends the journal there:
the chunks before it are whole.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from protocol.rules.trajectory import ROW_KEYS, trajectory_arrays

JOURNAL_FILE = "trajectory.journal"
JOURNAL_VERSION = 1
CHUNK_WALL_S = 1.0
"""A chunk is appended once this much wall time has passed since the last one."""
_MAX_RECORD = 1 << 32


def _record(body: bytes) -> bytes:
    return len(body).to_bytes(8, "big") + body + zlib.crc32(body).to_bytes(4, "big")


class JournalWriter:
    """Appends the rows of a recorder (`rows`, and an array per `ROW_KEYS` name) to the journal
    in `folder`. A write that fails (a full disk) turns the journal off and says why once: the
    run goes on, its end still writes the trajectory whole."""

    def __init__(self, folder: Path, robots: list[str], dt: float,
                 chunk_wall_s: float = CHUNK_WALL_S) -> None:
        self.path = Path(folder) / JOURNAL_FILE
        self.chunk_wall_s = chunk_wall_s
        self.written = 0          # rows in the journal
        self.error: str | None = None
        self._due = time.monotonic() + chunk_wall_s
        self._fd: int | None = None
        header = json.dumps({"version": JOURNAL_VERSION, "robots": list(robots),
                             "dt": dt}).encode()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            self._write(_record(header))
        except OSError as err:
            self._fail(err)

    def _write(self, data: bytes) -> None:
        assert self._fd is not None
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view):]

    def _fail(self, err: OSError) -> None:
        self.error = f"the trajectory journal {self.path} is off: {err.strerror or err}"
        print(f"world: {self.error}", flush=True)
        self.close()

    def maybe_append(self, recorder: Any) -> None:
        """Append a chunk if one is due (cheap when it is not: one clock read)."""
        if self._fd is not None and time.monotonic() >= self._due:
            self.append(recorder)

    def append(self, recorder: Any) -> None:
        """The rows since the last chunk, now."""
        self._due = time.monotonic() + self.chunk_wall_s
        first, end = self.written, recorder.rows
        if self._fd is None or end <= first:
            return
        buffer = io.BytesIO()
        np.savez(buffer, first=np.array(first),
                 **{key: getattr(recorder, key)[first:end] for key in ROW_KEYS})
        try:
            self._write(_record(buffer.getvalue()))
        except OSError as err:
            self._fail(err)
            return
        self.written = end

    def could_make_room_for(self, recorder: Any) -> bool:
        """Whether the journal holds every row and removing it would free enough of its disk
        for the rows as an uncompressed .npz (else it stays: it may be all that is left)."""
        if self.error is not None or self.written != recorder.rows:
            return False
        needed = sum(getattr(recorder, key)[:recorder.rows].nbytes for key in ROW_KEYS)
        try:
            free = shutil.disk_usage(self.path.parent).free + self.path.stat().st_size
        except OSError:
            return False
        return free >= needed + (64 << 10)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def remove(self) -> None:
        """The trajectory is written whole: the journal is not needed."""
        self.close()
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass


def recover_trajectory(folder: Path, robots: list[str], dt: float) -> int | None:
    """A folder with a journal and no `trajectory.npz`: the .npz made from the journal's whole
    chunks (written whole or not at all), then the journal removed; the steps recovered, or
    None. A journal beside a trajectory, with no steps, or of another fleet (its robots and
    dt are not `robots` and `dt`) is removed; one that cannot be made into a trajectory (a
    full disk: OSError) stays, the only record of the steps."""
    from protocol.atomic_files import write_npz
    folder = Path(folder)
    journal = folder / JOURNAL_FILE
    if not journal.exists():
        return None
    arrays = None if (folder / "trajectory.npz").exists() else read_journal(journal)
    if arrays is not None and (list(arrays["robots"]) != list(robots) or (
            len(arrays["t"]) > 1 and not np.isclose(arrays["t"][1], dt))):
        arrays = None
    if arrays is not None:
        write_npz(folder / "trajectory.npz", arrays)
    journal.unlink()
    return None if arrays is None else int(arrays["t"].shape[0])


def read_journal(path: Path) -> dict[str, np.ndarray] | None:
    """The trajectory arrays of the whole chunks of a journal (None if it has none); a record
    cut short or damaged, and everything after it, is left out."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return None
    records = []
    at = 0
    while at + 8 <= len(data):
        size = int.from_bytes(data[at:at + 8], "big")
        body_end = at + 8 + size
        if size >= _MAX_RECORD or body_end + 4 > len(data):
            break
        body = data[at + 8:body_end]
        if zlib.crc32(body) != int.from_bytes(data[body_end:body_end + 4], "big"):
            break
        records.append(body)
        at = body_end + 4
    if not records:
        return None
    try:
        header = json.loads(records[0])
        robots, dt = [str(r) for r in header["robots"]], float(header["dt"])
    except (ValueError, KeyError, TypeError):
        return None
    parts: dict[str, list[np.ndarray]] = {key: [] for key in ROW_KEYS}
    expected = 0
    for body in records[1:]:
        try:           # the CRC finds damage, not a chunk made wrong: that ends it too
            with np.load(io.BytesIO(body), allow_pickle=False) as chunk:
                first = int(chunk["first"])
                rows = {key: chunk[key] for key in ROW_KEYS}
        except Exception:  # noqa: BLE001 (zipfile, numpy and key errors alike)
            break
        count = len(rows["pose"])
        if first != expected or count == 0 or any(len(v) != count for v in rows.values()) \
                or rows["pose"].shape[1:] != (len(robots), 3):
            break
        for key in ROW_KEYS:
            parts[key].append(rows[key])
        expected += count
    if expected == 0:
        return None
    joined = {key: np.concatenate(parts[key]) for key in ROW_KEYS}
    return trajectory_arrays(np.arange(expected) * dt, robots, joined)
