"""Run folders: `trajectory.npz`, `metrics.json`, `stats.json`, `status.json`, `scenario.yaml`,
the recording and the figures, written so that results are never lost or corrupt.

* Every file is written whole or not at all (`atomic_write`, protocol/atomic_files.py, which
  the world process uses too): to a temporary name beside it, flushed to disk, then renamed
  over the final name. A reader, a crash or a full disk never leaves a half file under a final
  name. The one exception is `history.jsonl`, a log appended to line by line while the run goes
  (orchestrator/run/history.py): whole but for, after a crash, its last line.
* A run replaces the results in its folder only when it is complete (`RunFolder`): a run into a
  folder that holds a previous run works in a staging folder beside it (`<out>.partial`) that is
  moved into place when the run completes. An interrupted or failed run keeps the previous run
  and leaves its partial results in the staging folder; into a new or empty folder, a run works
  in the folder itself. A folder that is neither empty nor a run folder is refused, so nothing
  of the user's is ever moved or deleted.
* One run per run folder: a run holds the folder's lock (`<out>.lock` beside it,
  folder_lock.py) from before it looks at the folder until its results are in place; a second
  run into the same folder is refused at once, naming the first.
* `status.json` says how the run ended: `{"status": "completed" | "interrupted" | "failed",
  "steps_done": k, "steps": N, "reason": "..."}`.
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from orchestrator.outputs.folder_lock import FolderBusy, FolderLock, lock_path
from protocol.atomic_files import (TEMPORARY_MARK, atomic_write, sync, write_json,
                                   write_text)
from protocol.scenario.serialise import scenario_to_dict
from protocol.scenario.spec import Scenario

if TYPE_CHECKING:
    from orchestrator.outputs.recording_plan import RecordingPlan

RUN_FILES = frozenset({"trajectory.npz", "metrics.json", "stats.json", "status.json",
                       "scenario.yaml", "recording.rrd", "figures", "logs", "stats", "pids.json",
                       "check.json", "history.jsonl", "trajectory.journal"})
"""What a run folder may hold (files and folders written by `fleet sim`, `fleet run` and
`fleet experiment`), besides the temporary names of writes in progress."""

STAGING_SUFFIX = TEMPORARY_MARK

RRD_FOOTER = b"RRF2FOOT"
"""The last record of a finished .rrd file. Rerun's file sink reports write errors only in its
own log, never to the caller, so a recording without it was cut short."""


class OutputError(Exception):
    """An output location that cannot be used, or a result file that could not be written:
    the path and the reason (the system's words for it). `before_run`: found before anything
    ran (a usage error)."""

    def __init__(self, path: str | Path, reason: str, *, before_run: bool = False) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = Path(path)
        self.reason = reason
        self.before_run = before_run


def output_error(err: OSError, path: str | Path, *, before_run: bool = False) -> OutputError:
    """An OSError as an OutputError naming the file it is about."""
    return OutputError(err.filename or path, err.strerror or str(err), before_run=before_run)


_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
"""libyaml's emitter where PyYAML has it (10x faster for a large fleet's scenario.yaml)."""


# --- one file --------------------------------------------------------------------------------

def write_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    from protocol.atomic_files import write_npz as write
    return write(path, arrays)


# --- a run folder's files --------------------------------------------------------------------

def write_scenario(out_dir: str | Path, scenario: Scenario) -> Path:
    """The resolved scenario (file plus overrides) as `scenario.yaml`; returns its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return write_text(out / "scenario.yaml", scenario_text(scenario))


def _flow_number(value: float) -> str:
    """A float YAML 1.1 reads back as that float (PyYAML needs a point in 1e-06)."""
    if not math.isfinite(value):
        return ".nan" if math.isnan(value) else (".inf" if value > 0 else "-.inf")
    text = repr(value)              # as json.dumps writes a finite float, faster
    if "e" in text and "." not in text:
        text = text.replace("e", ".0e")
    return text


def _flow(value: Any) -> str:
    """JSON-style flow YAML of a robot or an edge: strings quoted, floats exact."""
    if isinstance(value, float):
        return _flow_number(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_flow(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)}: {_flow(v)}" for k, v in value.items()) + "}"
    return json.dumps(value)


_PLAIN_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
_YAML_WORDS = {"yes", "no", "true", "false", "on", "off", "null", "y", "n"}


def _plain(name: Any) -> bool:
    """A string YAML reads back as itself without quotes."""
    return isinstance(name, str) and bool(_PLAIN_NAME.fullmatch(name)) \
        and name.lower() not in _YAML_WORDS


def _floats(values: Any) -> bool:
    return all(type(v) is float and math.isfinite(v) for v in values)


def _robot_line(robot: dict[str, Any]) -> str:
    """A robot as `fleet generate` writes one (read back by pattern, fast), where it has only
    a plain id, a pose and z of finite floats; else as `_flow` writes it."""
    if list(robot) == ["id", "pose", "z"] and _plain(robot["id"]) and \
            len(robot["pose"]) == 3 and len(robot["z"]) == 2 and \
            _floats(robot["pose"]) and _floats(robot["z"]):
        x, y, theta = (_flow_number(v) for v in robot["pose"])
        zx, zy = (_flow_number(v) for v in robot["z"])
        return f"{{id: {robot['id']}, pose: [{x}, {y}, {theta}], z: [{zx}, {zy}]}}"
    return _flow(robot)


def _edge_line(edge: Any) -> str:
    if isinstance(edge, list) and len(edge) == 3 and _plain(edge[0]) and _plain(edge[1]) \
            and _floats(edge[2:]):
        return f"[{edge[0]}, {edge[1]}, {_flow_number(edge[2])}]"
    return _flow(edge)


def scenario_text(scenario: Scenario) -> str:
    """`scenario.yaml`: the robots and the edges one a line (a large fleet's file is written
    in a fraction of a second and stays readable), the rest as PyYAML writes it."""
    data = scenario_to_dict(scenario)
    parts = []
    for key, value in data.items():
        if key == "robots":
            parts.append("robots:\n" + "".join(f"  - {_robot_line(r)}\n" for r in value))
        elif key == "graph" and value["edges"] and list(value) == ["edges"]:
            parts.append("graph:\n  edges:\n"
                         + "".join(f"    - {_edge_line(e)}\n" for e in value["edges"]))
        else:
            parts.append(yaml.dump({key: value}, Dumper=_DUMPER, sort_keys=False))
    return "".join(parts)


def write_run(out_dir: str | Path, scenario: Scenario, arrays: dict[str, np.ndarray],
              metrics: dict[str, Any] | Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """`scenario.yaml`, `trajectory.npz` and `metrics.json` into `out_dir`; returns the metrics.

    The trajectory, nearly all of the bytes, goes to disk in a thread while this one writes the
    scenario and the metrics (`metrics` may be the function that computes them, which then runs
    meanwhile too): storing the members, their CRC and the fsync release the GIL, so on two
    cores the write hides behind the rest (10,000 robots for 10 s: 480 MB, about a second).
    An error of either is raised here, after both have stopped; what failed is not left under
    its final name."""
    from concurrent.futures import ThreadPoolExecutor
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # leaving the pool waits for the thread, also when this side raised
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="trajectory") as pool:
        trajectory = pool.submit(write_npz, out / "trajectory.npz", arrays)
        write_scenario(out, scenario)
        measured = metrics() if callable(metrics) else metrics
        write_json(out / "metrics.json", measured)
    trajectory.result()                  # its OSError, naming trajectory.npz
    return measured


def add_to_metrics(out_dir: str | Path, key: str, value: Any) -> None:
    """One more entry in a run folder's metrics.json (rewritten whole)."""
    path = Path(out_dir) / "metrics.json"
    metrics = json.loads(path.read_text())
    metrics[key] = value
    write_json(path, metrics)


def write_status(out_dir: str | Path, status: str, steps_done: int, steps: int,
                 reason: str = "", **extra: Any) -> Path:
    """`status.json`: how the run ended ("completed", "interrupted" or "failed")."""
    return write_json(Path(out_dir) / "status.json", {
        "status": status, "steps_done": int(steps_done), "steps": int(steps), "reason": reason,
        **extra})


def read_status(run_dir: str | Path) -> dict[str, Any] | None:
    """The run's `status.json`, or None for a folder without one (older or unfinished)."""
    try:
        return json.loads((Path(run_dir) / "status.json").read_text())
    except (OSError, ValueError):
        return None


def estimated_trajectory_bytes(s: Scenario) -> int:
    """An upper bound of `trajectory.npz` (uncompressed): per step t, reference, exact_rounds
    and per robot pose, alpha, alpha_v, alpha_dot, cmd, cmd_applied, h, clearance and live."""
    n = len(s.robots)
    return s.steps * (8 + 16 + 8 + n * (8 * (3 + 2 + 2 + 2 + 2 + 2 + 1 + 1) + 1))


def read_trajectory(run_dir: str | Path) -> dict[str, np.ndarray]:
    with np.load(Path(run_dir) / "trajectory.npz") as data:
        arrays = {k: data[k] for k in data.files}
    if "live" not in arrays:        # run folders from before `live` was recorded
        arrays["live"] = np.ones(arrays["pose"].shape[:2], dtype=bool)
    return arrays


def read_run(run_dir: str | Path) -> tuple[Scenario, dict[str, np.ndarray]]:
    """The scenario and trajectory of a run folder (finished, interrupted or failed);
    ScenarioError if it is not one or it recorded no step."""
    from protocol.scenario.errors import ScenarioError
    from protocol.scenario.loading import load_scenario
    run = Path(run_dir)
    if not (run / "trajectory.npz").is_file():
        raise ScenarioError("", "not a run folder (no trajectory.npz)", str(run))
    arrays = read_trajectory(run)
    if arrays["t"].shape[0] == 0:
        status = read_status(run) or {}
        raise ScenarioError("", f"the run recorded no step ({status.get('status', 'unknown')}"
                            f"{': ' + status['reason'] if status.get('reason') else ''})",
                            str(run))
    return load_scenario(run / "scenario.yaml"), arrays


def write_recording_file(path: str | Path, scenario: Scenario, arrays: dict[str, np.ndarray],
                         recording_id: str, plan: "RecordingPlan | None" = None) -> Path:
    """The run as an .rrd file, whole or not at all: Rerun encodes into memory and this
    process writes the bytes, so a full disk is an OSError naming `path` (the file sink's
    writes failed silently, and its close hung), and a file without the footer is refused."""
    from orchestrator.outputs.recording import write_recording

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            tail = [b""]

            def put(data: bytes) -> None:
                f.write(data)
                tail[0] = data[-64:]
            write_recording(put, scenario, arrays, recording_id, plan=plan)
        if RRD_FOOTER not in tail[0]:
            raise OSError(errno.EIO, os.strerror(errno.EIO) + " (the recording was cut short)",
                          str(tmp))
    return atomic_write(path, write)


def write_figures_files(scenario: Scenario, arrays: dict[str, np.ndarray],
                        figures_dir: str | Path, rendered: dict[str, bytes] | None = None,
                        fmt: str = "png", dpi: int | None = None) -> list[Path]:
    """The paper-style figures, each whole or not at all: drawn (or, `rendered`, already drawn
    as PNG bytes) into a temporary folder beside `figures_dir`, then each moved into it."""
    target = Path(figures_dir)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}{STAGING_SUFFIX}-", dir=target.parent))
    try:
        if rendered is None:
            from orchestrator.outputs.figures import DPI, write_figures
            drawn = write_figures(scenario, arrays, tmp, fmt, dpi or DPI)
        else:
            drawn = []
            for name, png in rendered.items():
                drawn.append(tmp / f"{name}.png")
                drawn[-1].write_bytes(png)
        for path in drawn:
            sync(path)
        target.mkdir(exist_ok=True)
        written = []
        for path in drawn:
            written.append(target / path.name)
            os.replace(path, written[-1])
        return written
    except OSError as err:
        if not err.filename or Path(err.filename).parent == tmp:
            name = target / Path(err.filename).name if err.filename else target
            raise type(err)(err.errno, err.strerror, str(name)) from err
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_outputs(run_dir: str | Path, scenario: Scenario, arrays: dict[str, np.ndarray],
                  recording_id: str, *, figures: bool, recording: bool,
                  recording_path: Path | None = None,
                  drawing: "FigureDrawer | None" = None,
                  recording_plan: "RecordingPlan | None" = None) -> list[Path]:
    """The Rerun recording (`recording.rrd` unless a path is given) and the paper-style figures
    (`figures/`) of a run, each file whole or not at all. `drawing`: a `FigureDrawer` already
    given the run; its figures are written here after the recording, in the same order as
    when they are drawn in this process."""
    out = Path(run_dir)
    written: list[Path] = []
    try:
        if recording:
            path = recording_path or out / "recording.rrd"
            path.parent.mkdir(parents=True, exist_ok=True)
            written.append(write_recording_file(path, scenario, arrays, recording_id,
                                                recording_plan))
    finally:
        rendered = drawing.result() if drawing is not None else None
    if figures:
        written += write_figures_files(scenario, arrays, out / "figures", rendered)
    return written


class FigureDrawer:
    """A forked child that loads the plotting code at once and draws the figures as soon as it
    is given the run (`draw`), so importing matplotlib and drawing overlap the simulation, the
    run folder and the recording in this process (two cores). The arrays go down a pipe one at
    a time from where they are (`numpy.lib.format.write_array`: no copy in this process, one
    in the child, as drawing from shared pages would touch anyway). `result()` gives the PNG
    bytes (None: the child failed; the figures are then drawn here, so an error is raised
    where it happens)."""

    def __init__(self, pid: int, to_child: int, from_child: int) -> None:
        self.pid = pid
        self.to_child = to_child
        self.from_child = from_child
        self.given = False
        self.reaped = False

    @classmethod
    def start(cls) -> "FigureDrawer | None":
        """None where a fork is not safe: without fork, or with another thread in this
        process (a fork copies only the calling thread; a Zenoh session's threads could hold
        locks the child would wait on forever)."""
        import threading
        if not hasattr(os, "fork") or threading.active_count() != 1:
            return None
        down_read, down_write = os.pipe()
        up_read, up_write = os.pipe()
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:               # the child: load, wait for the run, draw, send, leave
            code = 1
            try:
                _die_with(parent)
                os.close(down_write)
                os.close(up_read)
                from orchestrator.outputs.figures import render_figures
                with os.fdopen(down_read, "rb") as pipe:
                    given = _read_run(pipe)       # EOF without data: the parent gave up
                if given is not None:
                    _send(up_write, render_figures(*given))
                    code = 0
            finally:
                os._exit(code)
        os.close(down_read)
        os.close(up_write)
        return cls(pid, down_write, up_read)

    def draw(self, scenario: Scenario, arrays: dict[str, np.ndarray]) -> None:
        import pickle
        try:
            with os.fdopen(self.to_child, "wb") as pipe:
                pickle.dump((scenario, list(arrays)), pipe)
                stream = _Writable(pipe)   # numpy writes a real file with tofile, unbuffered
                for array in arrays.values():
                    np.lib.format.write_array(stream, np.asanyarray(array), allow_pickle=False)
        except OSError:            # the child is gone; `result` says None
            pass
        self.given = True

    def result(self) -> dict[str, bytes] | None:
        """The figures drawn, or None (the child failed, or was already waited for: `result`
        and `discard` may each come after the other, on an error path)."""
        import pickle
        if self.reaped:
            return None
        if not self.given:
            self.discard()
            return None
        fd, self.from_child = self.from_child, -1      # closed by the `with`, whatever comes
        with os.fdopen(fd, "rb") as pipe:
            report = pipe.read()
        _, status = os.waitpid(self.pid, 0)
        self.reaped = True
        if os.waitstatus_to_exitcode(status) != 0:
            return None
        try:
            rendered = pickle.loads(report)
        except Exception:  # a truncated report: draw them here instead
            return None
        return rendered if isinstance(rendered, dict) else None

    def discard(self) -> None:
        """Not needed after all: the child is stopped (it may be drawing for a while) and
        waited for."""
        if self.reaped:
            return
        import signal
        try:
            os.kill(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        for fd in ((self.from_child,) if self.given else (self.to_child, self.from_child)):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.from_child = self.to_child = -1
        os.waitpid(self.pid, 0)
        self.reaped = True


def _die_with(parent: int) -> None:
    """This process is killed when `parent` ends, however it ends (a SIGKILLed or out of
    memory parent left its figure child drawing for minutes). Linux; elsewhere the child still
    leaves when the pipe to its parent closes."""
    import ctypes
    import signal
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:          # it went before prctl took effect
        os._exit(1)


def _read_run(pipe: Any) -> tuple[Scenario, dict[str, np.ndarray]] | None:
    """What `FigureDrawer.draw` sent (None: nothing, the parent gave up)."""
    import pickle
    try:
        scenario, keys = pickle.load(pipe)
    except EOFError:
        return None
    stream = _Readable(pipe)        # numpy reads a real file with fromfile, which seeks
    return scenario, {key: np.lib.format.read_array(stream, allow_pickle=False)
                      for key in keys}


class _Readable:
    """A pipe as numpy's `read_array` reads a stream that is no file: with `read` only."""

    def __init__(self, pipe: Any) -> None:
        self.read = pipe.read


class _Writable:
    """A pipe as numpy's `write_array` writes a stream that is no file: with `write` only (in
    chunks of the array, through the pipe's buffer, in order with what came before)."""

    def __init__(self, pipe: Any) -> None:
        self.write = pipe.write


def _send(fd: int, figures: dict[str, bytes]) -> None:
    import pickle
    view = memoryview(pickle.dumps(figures))
    while view:
        view = view[os.write(fd, view):]


# --- where a run writes ----------------------------------------------------------------------

def _ours(name: str) -> bool:
    """A temporary name of a write in progress (atomic_write, figures, the probe)."""
    return name.startswith(".") and (f"{STAGING_SUFFIX}-" in name or name.startswith(".probe-"))


def _entries(path: Path) -> list[str]:
    """What a folder holds, apart from temporary names of writes in progress."""
    return sorted(p.name for p in path.iterdir() if not _ours(p.name))


def is_run_folder(path: Path) -> bool:
    """A folder holding only what runs write, with a scenario or a status among it."""
    names = set(_entries(path))
    return bool(names & {"scenario.yaml", "status.json"}) and names <= RUN_FILES


def _bytes_in(folder: Path) -> int:
    """Disk space the files under `folder` take (0 if there is none)."""
    if not folder.is_dir():
        return 0
    return sum(p.lstat().st_blocks * 512 for p in folder.rglob("*") if p.is_file())


@dataclass
class RunFolder:
    """Where a run writes (`work`) and how its results reach `out` (`commit`), under the
    folder's lock (folder_lock.py) from `open` to `commit`: one run per run folder. The lock
    goes with the object too, so a caller keeps it until the run is over."""

    out: Path
    work: Path
    lock: FolderLock | None = field(default=None, repr=False, compare=False)

    @property
    def staged(self) -> bool:
        """The run works beside `out`, which holds a previous run until this one completes."""
        return self.work != self.out

    @classmethod
    def open(cls, out: str | Path, needs_bytes: int = 0) -> RunFolder:
        """Lock `out`, check it and create the folder the run writes into; OutputError
        (before_run) if it cannot be used: another run holds it, not a folder, not empty and
        not a run folder, not writable, or less free space than `needs_bytes`. Nothing is
        changed before every check has passed but the parent folders and the lock file, which
        a refused run removes again."""
        out = Path(out)
        if out.is_symlink():
            # the folder it points to is the run's (replaced by renaming); the link stays
            out = Path(os.path.realpath(out))
        if out.exists() and not out.is_dir():
            raise OutputError(out, f"{os.strerror(errno.ENOTDIR)} (it is a file)",
                              before_run=True)
        if out.exists() and os.path.ismount(out):
            raise OutputError(out, "is a mount point (a run folder is replaced by renaming; "
                              "give a folder inside it)", before_run=True)
        created = _make_parents(out)
        try:
            lock = _lock(out)
        except BaseException:
            _remove_made(created)
            raise
        try:
            return cls._open_locked(out, needs_bytes, lock)
        except BaseException:
            lock.release()
            _remove_made(created)
            raise

    @classmethod
    def _open_locked(cls, out: Path, needs_bytes: int, lock: FolderLock) -> RunFolder:
        """`open` once this process holds the folder: nobody else changes it meanwhile."""
        work = out
        if out.exists():
            try:
                entries = _entries(out)
            except OSError as err:
                raise output_error(err, out, before_run=True) from err
            if entries and not is_run_folder(out):
                shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
                raise OutputError(out, f"is not empty and not a run folder (it holds {shown}); "
                                  "give a new or empty folder", before_run=True)
            if entries:
                work = out.with_name(out.name + STAGING_SUFFIX)
                cls._check_staging(work)
        free = shutil.disk_usage(out.parent).free + _bytes_in(work)   # the staging is replaced
        if free < needs_bytes:
            raise OutputError(out, f"{os.strerror(errno.ENOSPC)} ({free // 1024} KB free; "
                              f"the trajectory needs up to {needs_bytes // 1024 + 1} KB)",
                              before_run=True)
        made = not work.exists()
        try:
            if work != out and work.exists():
                shutil.rmtree(work)       # an earlier unfinished run's staging folder
            work.mkdir(exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=work, prefix=".probe-"):
                pass
        except OSError as err:
            if made:
                _remove_made([work])
            raise output_error(err, out, before_run=True) from err
        return cls(out, work, lock)

    @staticmethod
    def _check_staging(staging: Path) -> None:
        """The staging folder of an earlier unfinished run may be replaced; anything else of
        that name is left alone (and the run refused)."""
        if not (staging.exists() or staging.is_symlink()):
            return
        if staging.is_dir() and not staging.is_symlink() and (
                not _entries(staging) or is_run_folder(staging)):
            return
        raise OutputError(staging, "is in the way of the staging folder of this run and is not "
                          "a run folder; move it", before_run=True)

    def commit(self, complete: bool) -> Path:
        """Put the results in place and return where they are: a complete run replaces the
        previous one in `out`; an unfinished one stays in the staging folder when `out` holds a
        previous run."""
        try:
            if not self.staged or not complete:
                return self.work
            aside = self.out.with_name(f".{self.out.name}.replaced-{os.getpid()}")
            try:
                os.replace(self.out, aside)
                try:
                    os.replace(self.work, self.out)
                except OSError:
                    os.replace(aside, self.out)
                    raise
            except OSError as err:
                raise output_error(err, self.out) from err
            shutil.rmtree(aside, ignore_errors=True)
            return self.out
        finally:
            self.release()         # the results are where they stay: the next run may come

    def release(self) -> None:
        """Give the folder up (`commit` does; again: nothing)."""
        if self.lock is not None:
            self.lock.release()

    def describe(self, where: Path) -> str:
        """Where the results are, and what became of the previous run."""
        if where == self.out:
            return str(where)
        return f"{where} (the previous run in {self.out} is kept)"


def _make_parents(out: Path) -> list[Path]:
    """The folders missing above `out` (where its lock file goes), made; innermost first."""
    parents = Path(os.path.abspath(out)).parents
    existing = next(p for p in parents if p.exists())
    if not existing.is_dir():          # a file on the way
        raise OutputError(out, os.strerror(errno.ENOTDIR), before_run=True)
    missing = [p for p in parents if not p.exists()]
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        _remove_made(missing)
        raise output_error(err, out, before_run=True) from err
    return missing


def _remove_made(made: list[Path]) -> None:
    """The folders a refused run made, innermost first, as long as they are empty."""
    for folder in made:
        try:
            folder.rmdir()
        except OSError:
            break


def _lock(out: Path) -> FolderLock:
    """The lock of `out`; OutputError (before_run) naming the run that holds it, or why the
    lock file cannot be made."""
    path = lock_path(out)
    try:
        return FolderLock.take(path)
    except FolderBusy as busy:
        raise OutputError(out, f"another run is writing this folder: {busy.holder.describe()}; "
                          f"wait for it to end or give another folder", before_run=True) from None
    except OSError as err:
        raise OutputError(out, f"{err.strerror or err} (its lock file {path.name} beside it)",
                          before_run=True) from err
