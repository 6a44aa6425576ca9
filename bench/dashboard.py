"""Does the live dashboard slow a realtime run? Missed periods with and without it.

    python bench/dashboard.py [--robots 10] [--seconds 10] [--repeats 2]

Runs the fleet in realtime at 40 Hz (dt = 25 ms) with and without `--web`, alternating, and
prints missed robot-periods, stale inputs and the dashboard's frames drawn.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from fleet import scenario_for  # noqa: E402

from orchestrator.run.outcome import DashboardOptions  # noqa: E402

from orchestrator.run.fleet_run import run_fleet  # noqa: E402
from orchestrator.run.processes import free_ports  # noqa: E402
from orchestrator.run.processes import stop_all  # noqa: E402


def one(n: int, seconds: float, dashboard: bool) -> dict:
    s = scenario_for(n, seconds)
    options = None
    if dashboard:
        web, grpc = free_ports(2)
        options = DashboardOptions(web=True, web_port=web, grpc_port=grpc)
    with tempfile.TemporaryDirectory() as tmp:
        result = run_fleet(s, Path(tmp) / "run", realtime=True, show_progress=False,
                           dashboard=options)
        drawn = ""
        if result.dashboard is not None:
            stop_all([result.dashboard], grace_s=0.0)
            log = (Path(tmp) / "run" / "logs" / "dashboard.log").read_text()
            match = re.search(r"drew (\d+) of (\d+) frames", log)
            drawn = f"{match.group(1)}/{match.group(2)}" if match else "?"
    m = result.metrics
    return {"missed": m["missed_period_fraction"] * 100, "stale": m["stale_input_periods"],
            "p99": m["message_age_ms_p99_max"], "drawn": drawn}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    print(f"{args.robots} robots, realtime 40 Hz, {args.seconds:g} s per run")
    print(f"{'dashboard':<11}{'missed %':>10}{'stale':>8}{'age p99 ms':>12}{'frames drawn':>14}")
    for _ in range(args.repeats):
        for dashboard in (False, True):
            r = one(args.robots, args.seconds, dashboard)
            print(f"{'web' if dashboard else 'none':<11}{r['missed']:>10.2f}{r['stale']:>8}"
                  f"{r['p99']:>12.2f}{r['drawn']:>14}", flush=True)


if __name__ == "__main__":
    main()
