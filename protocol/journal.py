"""The world's trajectory journal: the steps done so far, appended to a file in chunks, so that
a world that dies (SIGKILL, a crash, its machine) leaves all but its last chunk behind.

The world holds the trajectory in memory and writes `trajectory.npz` whole at its end; beside
it, every second or so of stepping (and whenever the run is held), it appends the rows since
the last chunk to `trajectory.journal`, and removes the journal once the .npz is written. Who
finds a journal without a trajectory (the orchestrator for a world on its machine, a host
daemon for one on its host) rebuilds the .npz from it.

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


def recover_trajectory(folder: Path) -> int | None:
    """A folder with a journal and no `trajectory.npz`: the .npz made from the journal's whole
    chunks (written whole or not at all), the journal removed; the steps recovered, or None
    when there was nothing to recover."""
    from protocol.atomic_files import write_npz
    folder = Path(folder)
    if (folder / "trajectory.npz").exists():
        return None
    arrays = read_journal(folder / JOURNAL_FILE)
    if arrays is None:
        return None
    write_npz(folder / "trajectory.npz", arrays)
    (folder / JOURNAL_FILE).unlink()
    return int(arrays["t"].shape[0])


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
        robots, dt = list(header["robots"]), float(header["dt"])
    except (ValueError, KeyError, TypeError):
        return None
    parts: dict[str, list[np.ndarray]] = {key: [] for key in ROW_KEYS}
    expected = 0
    for body in records[1:]:
        with np.load(io.BytesIO(body)) as chunk:
            if int(chunk["first"]) != expected:
                break
            rows = {key: chunk[key] for key in ROW_KEYS}
        for key in ROW_KEYS:
            parts[key].append(rows[key])
        expected += len(rows["pose"])
    if expected == 0:
        return None
    joined = {key: np.concatenate(parts[key]) for key in ROW_KEYS}
    return trajectory_arrays(np.arange(expected) * dt, robots, joined)
