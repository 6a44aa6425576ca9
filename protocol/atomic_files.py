"""Files written whole or not at all: to a temporary name beside the file, flushed to disk,
then renamed over the final name, so a reader, a crash, an interrupt or a full disk never leaves
a half file under a final name. Used for every result file of a run."""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

TEMPORARY_MARK = ".partial"


def temporary_name(path: Path) -> Path:
    """Hidden, unique to this process, and with the same suffix (numpy adds `.npz` to a name
    without it; matplotlib picks the format from it)."""
    return path.with_name(f".{path.stem}{TEMPORARY_MARK}-{os.getpid()}{path.suffix}")


def is_temporary_name(name: str) -> bool:
    """A name `temporary_name` gives (a write in progress, or one a killed process left)."""
    return name.startswith(".") and f"{TEMPORARY_MARK}-" in name


def remove_leftover_writes(folder: str | Path) -> list[Path]:
    """Remove the temporary files under `folder` that writers killed mid-write left behind
    (a SIGKILL skips `atomic_write`'s own cleanup). Only once every writer has stopped: a live
    write's temporary file would go too. Returns what was removed."""
    removed = []
    for path in sorted(Path(folder).rglob(f".*{TEMPORARY_MARK}-*")):
        if path.is_file() and not path.is_symlink() and is_temporary_name(path.name):
            try:
                path.unlink()
                removed.append(path)
            except OSError:
                pass
    return removed


def sync(path: str | Path) -> None:
    """Flush a written file to disk (a full disk may report only here)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: str | Path, writer: Callable[[Path], object]) -> Path:
    """`writer(temporary_path)` writes the file; it is then flushed and renamed to `path`. On any
    error (or an interrupt) the temporary file is removed and `path` is left as it was; an
    OSError names `path`, not the temporary name."""
    path = Path(path)
    tmp = temporary_name(path)
    try:
        writer(tmp)
        sync(tmp)
        os.replace(tmp, path)
    except BaseException as err:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        if isinstance(err, OSError) and err.errno is not None:
            raise type(err)(err.errno, err.strerror, str(path)) from err
        raise
    return path


def write_text(path: str | Path, text: str) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_text(text))


def write_csv(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """A table of dict rows, its columns every key in order of first appearance, written
    whole or not at all (a reader never sees half a table)."""
    import csv
    import io
    text = io.StringIO()
    writer = csv.DictWriter(text, list(dict.fromkeys(k for row in rows for k in row)))
    writer.writeheader()
    writer.writerows(rows)
    return write_text(path, text.getvalue())


def write_json(path: str | Path, body: Any) -> Path:
    return write_text(path, json.dumps(body, indent=2) + "\n")


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write `data` atomically, creating the folder if needed."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda tmp: tmp.write_bytes(data))


NPZ_COMPRESSION = zipfile.ZIP_STORED
"""`.npz` members are stored, not deflated: on a large fleet's float trajectory zlib gains
less than 2x even at level 1 and took longer than the run (1000 robots for 60 s: 5.9 s at
level 1 against 1.3 s stored and 1.5 s of stepping); `fleet sim --record-every K` is the way to
a smaller file."""


def write_npz(path: str | Path, arrays: dict[str, Any]) -> Path:
    """Arrays as an uncompressed `.npz` (what `numpy.load` reads), written atomically."""
    import numpy as np

    def write(tmp: Path) -> None:
        with zipfile.ZipFile(tmp, "w", compression=NPZ_COMPRESSION) as archive:
            for name, value in arrays.items():
                with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
    return atomic_write(path, write)
