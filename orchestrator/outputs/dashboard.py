"""The live dashboard: a separate process that subscribes to the world's frames over Zenoh and
logs them to Rerun. No control code knows about it; if it falls behind it skips frames (only the
newest is drawn), so it never holds the run back.

    python -m orchestrator.outputs.dashboard --scenario S --run RUN --connect ENDPOINT [--web] [--native]

`--web` serves gRPC and the web viewer on `--bind` (127.0.0.1 by default) and keeps serving after
the run until it is stopped; `--native` spawns the native viewer when there is a display.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import rerun as rr

from orchestrator.outputs.recording import Frame as ViewFrame
from orchestrator.outputs.recording import FrameLogger, blueprint, log_static
from orchestrator.outputs.viewer import WebViewer, has_display, spawn_native, web_sink
from protocol.wire import keys
from protocol.wire.messages import Control, Frame
from protocol.scenario.spec import Scenario
from protocol.session.transport import LivelinessChange, Sample, Transport, add_transport_args


def to_view_frame(msg: Frame, ids: tuple[str, ...]) -> ViewFrame:
    n = len(ids)
    return ViewFrame(msg.step, msg.t, np.array(msg.pose).reshape(n, 3),
                     np.array(msg.alpha_v).reshape(n, 2), np.array(msg.cmd).reshape(n, 2),
                     np.array(msg.h), np.array(msg.clearance), np.array(msg.reference),
                     np.array(msg.edge_age_ms), np.array(msg.edge_stale),
                     np.array(msg.command_rate_hz),
                     np.array([rid not in msg.lost for rid in ids]))


def reference_path(s: Scenario, points: int = 2000) -> np.ndarray:
    from model.reference import evaluate
    times = np.linspace(0.0, s.duration, points)
    return np.array([evaluate(s.reference, float(t))[0] for t in times])


def run_dashboard(s: Scenario, run: str, transport: Transport, *, web: bool, native: bool,
                  web_port: int, grpc_port: int, bind: str, log_dir: Path | None) -> int:
    rec = rr.RecordingStream("formation-lab", recording_id=run)
    viewer = None
    frames = shown = 0
    try:
        if web:
            rec.set_sinks(web_sink(bind, grpc_port), default_blueprint=blueprint(s, follow=True))
            try:
                viewer = WebViewer(grpc_port, web_port, bind,
                                   log_dir / "web-viewer.log" if log_dir else None)
            except OSError as e:
                print(f"dashboard: error: cannot serve the web viewer on {bind}:{web_port}: "
                      f"{e.strerror or e}", flush=True)
                return 1
            print(f"dashboard: web viewer at {viewer.url}", flush=True)
        elif native and has_display():
            spawn_native(rec, blueprint(s, follow=True))
        else:
            print("dashboard: no display for the native viewer; nothing to show (use --web)",
                  flush=True)
        transport.subscribe(keys.frame(run), "frame")
        transport.subscribe(keys.control(run), "control")
        for who in (keys.WORLD, keys.ORCHESTRATOR):
            transport.watch_liveliness(keys.alive(run, who))
        transport.declare_token(keys.alive(run, keys.DASHBOARD))
        seen: set[str] = set()
        ready = False
        logger = FrameLogger(rec, s, plot_every=1 if len(s.robots) <= 25 else 4)
        log_static(rec, s, reference_path(s))
        running = True
        while running:
            item = transport.poll(0.5)
            if isinstance(item, LivelinessChange):
                who = keys.last_chunk(item.key)
                (seen.add if item.alive else seen.discard)(who)
                if not item.alive and who == keys.ORCHESTRATOR and not web:
                    running = False
                if not ready and {keys.WORLD, keys.ORCHESTRATOR} <= seen:
                    transport.declare_token(keys.ready(run, keys.DASHBOARD))
                    ready = True
                continue
            if not isinstance(item, Sample):
                continue
            if item.tag == "control":
                msg = transport.decode(item, Control, keys.ORCHESTRATOR)
                if isinstance(msg, Control) and msg.command == "stop" and not web:
                    running = False
                continue
            newest = item
            while not transport.inbox.empty():       # behind: draw only the newest frame
                nxt = transport.poll(0)
                if isinstance(nxt, Sample) and nxt.tag == "frame":
                    newest = nxt
                    frames += 1
            msg = transport.decode(newest, Frame, keys.WORLD)
            frames += 1
            if isinstance(msg, Frame):
                logger.log(to_view_frame(msg, s.robot_ids))
                shown += 1
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        print(f"dashboard: drew {shown} of {frames} frames", flush=True)
        if viewer is not None:
            viewer.stop()
        rec.disconnect()


def build_parser(prog: str = "python -m orchestrator.outputs.dashboard") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="Live Rerun dashboard of a run.")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--scenario", type=Path)
    source.add_argument("--params-from-run", action="store_true",
                        help="ask the run's orchestrator for the scenario over Zenoh")
    parser.add_argument("--run", required=True)
    parser.add_argument("--web", action="store_true", help="serve the web viewer")
    parser.add_argument("--native", action="store_true", help="spawn the native viewer")
    parser.add_argument("--web-port", type=int, default=9090)
    parser.add_argument("--grpc-port", type=int, default=9876)
    parser.add_argument("--bind", default="127.0.0.1")
    parser.add_argument("--log-dir", type=Path, default=None)
    parser.add_argument("--start-timeout", type=float, default=60.0)
    parser.add_argument("--key-file", type=Path, default=None, metavar="FILE",
                        help="the run key (default: the first line of standard input)")
    add_transport_args(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from protocol.shell import leave_when_orphaned
    leave_when_orphaned()
    from protocol.shell import run_process
    return run_process("dashboard", args, lambda s, transport: run_dashboard(
        s, args.run, transport, web=args.web, native=args.native, web_port=args.web_port,
        grpc_port=args.grpc_port, bind=args.bind, log_dir=args.log_dir))


if __name__ == "__main__":
    sys.exit(main())
