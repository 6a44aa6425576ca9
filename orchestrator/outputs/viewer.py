"""Showing recordings: the native viewer where there is a display, the web viewer on localhost.

Every server started here binds 127.0.0.1 unless the caller passes another address. The web
viewer is the `rerun` binary itself (not its Python wrapper, whose pid would orphan the server
when killed), in its own process group, stopped with the group.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import numpy as np
import rerun as rr

from orchestrator.outputs.recording import blueprint, log_run
from orchestrator.outputs.results import write_recording_file
from protocol.scenario.spec import Scenario


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_binary() -> str:
    import rerun_cli
    return str(Path(rerun_cli.__file__).parent / "rerun")


def viewer_url(web_port: int, grpc_url: str, host: str = "127.0.0.1") -> str:
    return f"http://{host}:{web_port}/?url={urllib.parse.quote(grpc_url, safe='')}"


def grpc_url(grpc_port: int, host: str = "127.0.0.1") -> str:
    return f"rerun+http://{host}:{grpc_port}/proxy"


def start_web_viewer(grpc: str, web_port: int, bind: str, log_path: Path | None = None
                     ) -> subprocess.Popen:
    """Serve the web viewer (HTTP only) that connects to an existing gRPC server."""
    log = open(log_path, "wb") if log_path else subprocess.DEVNULL
    return subprocess.Popen([rerun_binary(), "--serve-web", "--bind", bind,
                             "--web-viewer-port", str(web_port), grpc],
                            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def stop_group(proc: subprocess.Popen | None, timeout: float = 2.0) -> None:
    if proc is None or proc.poll() is not None:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=timeout)
            return
        except subprocess.TimeoutExpired:
            continue


def replay(s: Scenario, arrays: dict[str, np.ndarray], name: str, *, save: Path | None,
           web: bool, web_port: int, grpc_port: int, bind: str) -> int:
    """Log a finished run to a file, a web viewer (until Ctrl-C) or the native viewer."""
    if save is not None:
        write_recording_file(save, s, arrays, f"replay-{name}")
        print(f"fleet replay: wrote {save}")
        if not web:
            return 0
    if not web and not has_display():
        print("fleet replay: error: no display here; use --web to serve the web viewer on "
              "localhost, or --save FILE.rrd", file=sys.stderr)
        return 1
    rec = rr.RecordingStream("formation-lab", recording_id=f"replay-{name}")
    viewer = None
    try:
        if web:
            rec.set_sinks(rr.GrpcServerSink(bind_ip=bind, port=grpc_port),
                          default_blueprint=blueprint(s, live=False))
            viewer = start_web_viewer(grpc_url(grpc_port, bind), web_port, bind)
            log_run(rec, s, arrays)
            url = viewer_url(web_port, grpc_url(grpc_port, bind), bind)
            print(f"fleet replay: web viewer at {url}  (Ctrl-C to stop)", flush=True)
            while viewer.poll() is None:
                time.sleep(0.2)
            print("fleet replay: the web viewer exited", file=sys.stderr)
            return 1
        rr.spawn(recording=rec, default_blueprint=blueprint(s, live=False))
        log_run(rec, s, arrays)
        rec.flush()
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        stop_group(viewer)
        rec.disconnect()
