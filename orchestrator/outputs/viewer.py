"""Showing recordings: the native viewer where there is a display, the web viewer on localhost.

Every server started here binds 127.0.0.1 unless the caller passes another address. The web
viewer is the `rerun` binary itself (not its Python wrapper, whose pid would orphan the server
when killed), in its own process group, stopped with the group. Its plain address opens the run:
a small redirect in this process answers there (Rerun's own page at a bare address is its welcome
screen, which knows no run). Every viewer started here has Rerun's usage-data collection off.
"""

from __future__ import annotations

import http.server
import json
import os
import signal
import socket
import subprocess
import sys
import threading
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


def plain_url(web_port: int, host: str = "127.0.0.1") -> str:
    return f"http://{host}:{web_port}/"


def web_sink(bind: str, grpc_port: int) -> rr.GrpcServerSink:
    """The gRPC server a web viewer reads a run from. It sends a viewer that connects late the
    newest data first: with the blueprint's `follow` the viewer opens at the run's live end (or
    its end, when it is over) and fills in the past behind it. Oldest first, as Rerun sends by
    default, a browser opened after a 200 s lockstep run drew it from t = 0 at about 2 s of run
    a second (headless, software rendering): its end was a minute and a half away."""
    return rr.GrpcServerSink(bind_ip=bind, port=grpc_port, newest_first=True)


def viewer_config_home() -> Path | None:
    """A config folder for the viewers this project starts, in which Rerun's usage data is off.

    Rerun reads `rerun/analytics.json` under `$XDG_CONFIG_HOME`; given this folder instead, a
    viewer neither prints the usage-data notice nor collects anything, and the user's own Rerun
    settings stay as they are. None where the folder cannot be written (the viewer then runs with
    the user's settings)."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    home = base / "formation-lab" / "rerun-viewer"
    config = home / "rerun" / "analytics.json"
    wanted = {"analytics_enabled": False, "analytics_id": "0" * 32, "metadata": {},
              "config_file_path": str(config), "data_dir_path": str(home / "data")}
    try:
        if not config.exists() or json.loads(config.read_text()) != wanted:
            config.parent.mkdir(parents=True, exist_ok=True)
            temporary = config.with_name(f".analytics.json.{os.getpid()}")
            temporary.write_text(json.dumps(wanted))
            os.replace(temporary, config)
    except (OSError, ValueError):
        return None
    return home


def viewer_environment() -> dict[str, str]:
    env = dict(os.environ)
    home = viewer_config_home()
    if home is not None:
        env["XDG_CONFIG_HOME"] = str(home)
    return env


def _free_port(bind: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((bind, 0))
        return s.getsockname()[1]


class _Redirect(http.server.BaseHTTPRequestHandler):
    """Every request at the plain address goes to the viewer with the run's gRPC address, both
    named by the host the browser used (so an address other than loopback works too)."""

    viewer_port: int
    grpc_port: int
    fallback_host: str

    def do_GET(self) -> None:
        host = urllib.parse.urlsplit(f"//{self.headers.get('Host', '')}").hostname \
            or self.fallback_host
        if ":" in host:
            host = f"[{host}]"
        self.send_response(302)
        self.send_header("Location", viewer_url(self.viewer_port,
                                                grpc_url(self.grpc_port, host), host))
        self.send_header("Content-Length", "0")
        self.end_headers()

    do_HEAD = do_GET

    def log_message(self, format: str, *args: object) -> None:     # no line per request
        pass


class WebViewer:
    """The Rerun web viewer of a run at `http://BIND:WEB_PORT/`: the `rerun` binary serves the
    viewer on a free port of its own, and a redirect at the plain address sends the browser there
    with the run's gRPC address in the query."""

    def __init__(self, grpc_port: int, web_port: int, bind: str, log_path: Path | None = None):
        fallback = "127.0.0.1" if bind in ("0.0.0.0", "") else bind
        handler = type("Redirect", (_Redirect,), {
            "grpc_port": grpc_port, "fallback_host": fallback})
        self._front = http.server.ThreadingHTTPServer((bind, web_port), handler)
        self._front.daemon_threads = True
        handler.viewer_port = _free_port(bind)
        log = open(log_path, "wb") if log_path else subprocess.DEVNULL
        try:
            self.process = subprocess.Popen(
                [rerun_binary(), "--serve-web", "--bind", bind,
                 "--web-viewer-port", str(handler.viewer_port), grpc_url(grpc_port, fallback)],
                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                start_new_session=True, env=viewer_environment())
        except BaseException:
            self._front.server_close()
            raise
        finally:
            if log_path:
                log.close()
        self.url = plain_url(web_port, fallback)
        self._thread = threading.Thread(target=self._front.serve_forever, name="viewer-redirect",
                                        daemon=True)
        self._thread.start()

    def poll(self) -> int | None:
        return self.process.poll()

    def stop(self) -> None:
        self._front.shutdown()
        self._front.server_close()
        stop_group(self.process)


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


def spawn_native(rec: rr.RecordingStream, default_blueprint) -> None:
    """The native viewer, with Rerun's usage data off (rr.spawn passes this process's
    environment on to the viewer it starts)."""
    home = viewer_config_home()
    before = os.environ.get("XDG_CONFIG_HOME")
    if home is not None:
        os.environ["XDG_CONFIG_HOME"] = str(home)
    try:
        rr.spawn(recording=rec, default_blueprint=default_blueprint)
    finally:
        if before is None:
            os.environ.pop("XDG_CONFIG_HOME", None)
        else:
            os.environ["XDG_CONFIG_HOME"] = before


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
            rec.set_sinks(web_sink(bind, grpc_port),
                          default_blueprint=blueprint(s, live=False, follow=True))
            try:
                viewer = WebViewer(grpc_port, web_port, bind)
            except OSError as e:
                print(f"fleet replay: error: cannot serve the web viewer on {bind}:{web_port}: "
                      f"{e.strerror or e}", file=sys.stderr)
                return 1
            log_run(rec, s, arrays)
            print(f"fleet replay: web viewer at {viewer.url}  (it opens at the run's end; "
                  "Ctrl-C to stop)", flush=True)
            while viewer.poll() is None:
                time.sleep(0.2)
            print("fleet replay: the web viewer exited", file=sys.stderr)
            return 1
        spawn_native(rec, blueprint(s, live=False, follow=True))
        log_run(rec, s, arrays)
        rec.flush()
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        if viewer is not None:
            viewer.stop()
        rec.disconnect()
