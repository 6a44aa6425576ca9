"""A fleet across hosts: lockstep steps per second on one host vs three, plain and secure,
start-up through host daemons, and the clock offsets the orchestrator measures.

    sudo python bench/hosts.py [--seconds 20] [--ready 6,25]

Secure: the hosts' daemons run with `--certs` (routers; a router per host for the run, every
process its client over mutual TLS, the access rules); on one host, `--secure` (one router).
The routers' CPU time per message is their CPU time (as they report at their stop) over the
samples every process received.

Three hosts are network namespaces on a bridge with private addresses that exist only inside
them (the tests' `tests/netns.py`), one `fleet host` daemon each; the orchestrator runs in the
first. One host is the same scenario run by `fleet run` on loopback. Inside one machine every
namespace shares one clock, so the true offset is 0 and the measured one shows the method's
error. Needs root and iproute2.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests"))

from netns import NetnsHosts, why_not_available  # noqa: E402
from reference import grid_scenario  # noqa: E402

from orchestrator.security.certs import LOCAL_HOST, make_certs  # noqa: E402
from orchestrator.run.fleet_run import run_fleet  # noqa: E402
from protocol.scenario.serialise import scenario_to_dict  # noqa: E402
from protocol.scenario.loading import load_scenario  # noqa: E402


def six_robots(seconds: float) -> dict:
    raw = yaml.safe_load((ROOT / "configs/paper-10-agents.yaml").read_text())
    keep = {f"r{i}" for i in range(1, 7)}
    raw.update(name="six-robots", duration=seconds,
               robots=[r for r in raw["robots"] if r["id"] in keep])
    raw["graph"]["edges"] = [e for e in raw["graph"]["edges"] if set(e[:2]) <= keep]
    return raw


def over_hosts(net: NetnsHosts, config: Path, out: Path) -> dict:
    topology = ["--secure", "--certs", str(net.certs)] if net.certs else [
        "--insecure", "--listen", net.orchestrator_endpoint]
    done = net.run_in(net.names[0], [
        sys.executable, "-m", "orchestrator.cli", "run", str(config), "--out", str(out),
        "--quiet", "--no-recording", "--no-figures", *topology, "--hosts", ",".join(net.names),
        *net.connect_args()], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, stderr = done.communicate(timeout=1800)
    if done.returncode != 0:
        raise SystemExit(f"run over hosts failed: {stderr}")
    metrics = json.loads((out / "metrics.json").read_text())
    stats = json.loads((out / "stats.json").read_text())
    return {"metrics": metrics, "hosts": stats["hosts"], "run_s": stats["orchestrator"]["run_s"],
            "router_us_per_message": router_cost(stats)}


def router_cost(stats: dict) -> float | None:
    """The routers' CPU time per delivered message [us] (None: a plain run)."""
    routers = stats.get("routers")
    if not routers:
        return None
    delivered = sum(row["received"] for row in stats["links"])
    return sum(r.get("cpu_s", 0.0) for r in routers.values()) / delivered * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0,
                        help="simulated seconds of the 6-robot case (default 20)")
    parser.add_argument("--ready", default="6,25",
                        help="fleet sizes whose time to ready is measured (default 6,25)")
    args = parser.parse_args()
    problem = why_not_available()
    if problem:
        raise SystemExit(f"bench/hosts.py: {problem}")
    work = Path(tempfile.mkdtemp(prefix="bench-hosts-"))
    six = work / "six.yaml"
    six.write_text(yaml.safe_dump(six_robots(args.seconds)))
    s = load_scenario(six)
    sizes = [int(x) for x in args.ready.split(",") if x]
    grids = {}
    for n in sizes:
        if n != 6:
            side = {25: (5, 5), 50: (10, 5), 100: (10, 10)}[n]
            grids[n] = work / f"grid-{n}.yaml"
            grids[n].write_text(yaml.safe_dump(scenario_to_dict(
                grid_scenario(side[0], rows=side[1], duration=2.0))))
    certs = work / "certs"
    names = NetnsHosts(3, work).names
    ids = sorted({*s.robot_ids, *(i for g in grids.values() for i in load_scenario(g).robot_ids)})
    make_certs(certs, ids, [LOCAL_HOST, *names], {h: [NetnsHosts(3, work).address(h)]
                                                   for h in names})
    print(f"6 robots, {s.steps} lockstep steps")
    one: dict[str, float] = {}
    for mode in ("plain", "secure"):
        local = run_fleet(s, work / f"one-host-{mode}", show_progress=False,
                          certs=certs if mode == "secure" else None)
        one[mode] = s.steps / local.run_s
        cost = router_cost(local.stats)
        print(f"  one host, {mode:6s} {one[mode]:7.1f} steps/s ({one[mode] * s.dt:5.1f}x real "
              f"time), ready in {local.startup_s:.2f} s"
              + (f"; router CPU {cost:.1f} us per message" if cost else ""))
    for mode in ("plain", "secure"):
        with NetnsHosts(3, work, certs=certs if mode == "secure" else None) as net:
            three = over_hosts(net, six, work / f"three-hosts-{mode}")
            rate = s.steps / three["run_s"]
            cost = three["router_us_per_message"]
            print(f"  three netns hosts, {mode:6s} {rate:7.1f} steps/s ({rate * s.dt:5.1f}x "
                  f"real time), ready in {three['metrics']['startup_s']:.2f} s  (ratio to one "
                  f"host {rate / one[mode]:.2f})"
                  + (f"; routers' CPU {cost:.1f} us per message" if cost else ""))
            for name, info in three["hosts"].items():
                print(f"    clock offset {name}: {info['clock_offset_s'] * 1e6:+8.1f} us "
                      f"(+- {info['clock_offset_uncertainty_s'] * 1e6:.0f} us; true offset 0)")
            for n in sizes:
                ready = three["metrics"]["startup_s"] if n == 6 else over_hosts(
                    net, grids[n], work / f"grid-{n}-{mode}")["metrics"]["startup_s"]
                print(f"    {n:3d} robots over 3 hosts, {mode}: ready {ready:.2f} s after "
                      f"`fleet run --hosts`")
    print(f"(run folders in {work})")


if __name__ == "__main__":
    main()
