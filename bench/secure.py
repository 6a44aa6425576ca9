"""Secure runs against plain ones on this machine, in one invocation (no timed tests).

    python bench/secure.py [--repeat 3] [--seconds 20] [--robots 25]

Prints, for the paper's 4-agent case in lockstep: steps per second of the run (the world's
wall time over its steps) plain and --secure, alternating so both see the same machine load;
then the bring-up of a secure fleet of a 5 x 5 grid (`--robots 25`: from the orchestrator's
start to every process ready, plain for comparison), and the router's CPU time per message it
delivered (its own CPU time, as it reports at its stop, over the samples every process
received)."""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from fleet import scenario_for  # noqa: E402

from orchestrator.security.certs import make_certs  # noqa: E402
from orchestrator.run.fleet_run import run_fleet  # noqa: E402


def one(s, certs: Path | None, folder: Path) -> dict:
    result = run_fleet(s, folder, show_progress=False, certs=certs)
    world = result.stats["processes"]["world"]
    delivered = sum(row["received"] for row in result.stats["links"])
    out = {"steps_per_s": s.steps / world["wall_s"], "startup_s": result.startup_s,
           "delivered": delivered}
    router = result.stats.get("routers", {}).get("local")
    if router is not None:
        out["router_cpu_s"] = router["cpu_s"]
        out["router_us_per_message"] = router["cpu_s"] / delivered * 1e6
        out["denied"] = router["denied"]
    return out


def run(repeat: int = 3, seconds: float = 20.0, robots: int = 25) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        small = scenario_for(4, seconds)
        big = scenario_for(robots, 5.0)
        certs = work / "certs"
        make_certs(certs, sorted({*small.robot_ids, *big.robot_ids}), ["local"])
        rows: dict[str, list[dict]] = {"plain": [], "secure": []}
        for i in range(repeat):
            for mode in ("plain", "secure"):
                rows[mode].append(one(small, certs if mode == "secure" else None,
                                      work / f"{mode}-{i}"))
        print(f"paper-4-agents, {small.steps} lockstep steps, {repeat} runs each "
              f"(median, min-max):")
        for mode, got in rows.items():
            rates = [r["steps_per_s"] for r in got]
            print(f"  {mode:7s} {statistics.median(rates):6.0f} steps/s "
                  f"({min(rates):.0f}-{max(rates):.0f})")
        secure = rows["secure"]
        per = [r["router_us_per_message"] for r in secure]
        print(f"  router CPU per delivered message: {statistics.median(per):.1f} us "
              f"({min(per):.1f}-{max(per):.1f}; {secure[0]['delivered']} messages a run)")
        up = {mode: one(big, certs if mode == "secure" else None, work / f"big-{mode}")
              for mode in ("plain", "secure")}
        print(f"{len(big.robots)} robots: bring-up (start to every process ready) plain "
              f"{up['plain']['startup_s']:.1f} s, secure {up['secure']['startup_s']:.1f} s; "
              f"lockstep {up['plain']['steps_per_s']:.0f} / "
              f"{up['secure']['steps_per_s']:.0f} steps/s; router CPU per delivered message "
              f"{up['secure']['router_us_per_message']:.1f} us")
        return {"small": rows, "big": up}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--robots", type=int, default=25)
    args = parser.parse_args()
    run(args.repeat, args.seconds, args.robots)
