"""A fleet across hosts: lockstep steps per second on one host vs three, start-up through host
daemons, and the clock offsets the orchestrator measures.

    sudo python bench/hosts.py [--seconds 20] [--ready 6,25]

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

from orchestrator.fleet_run import run_fleet  # noqa: E402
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
    done = net.run_in(net.names[0], [
        sys.executable, "-m", "orchestrator.cli", "run", str(config), "--out", str(out),
        "--quiet", "--no-recording", "--no-figures", "--insecure", "--hosts", ",".join(net.names),
        "--listen", net.orchestrator_endpoint, *net.connect_args()],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, stderr = done.communicate(timeout=1800)
    if done.returncode != 0:
        raise SystemExit(f"run over hosts failed: {stderr}")
    metrics = json.loads((out / "metrics.json").read_text())
    stats = json.loads((out / "stats.json").read_text())
    return {"metrics": metrics, "hosts": stats["hosts"],
            "run_s": stats["orchestrator"]["run_s"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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
    local = run_fleet(s, work / "one-host", show_progress=False)
    one = s.steps / local.run_s
    print(f"6 robots, {s.steps} lockstep steps")
    print(f"  one host (loopback):    {one:7.1f} steps/s ({one * s.dt:5.1f}x real time), "
          f"ready in {local.startup_s:.2f} s")
    with NetnsHosts(3, work) as net:
        three = over_hosts(net, six, work / "three-hosts")
        rate = s.steps / three["run_s"]
        print(f"  three netns hosts:      {rate:7.1f} steps/s ({rate * s.dt:5.1f}x real time), "
              f"ready in {three['metrics']['startup_s']:.2f} s  (ratio {rate / one:.2f})")
        for name, info in three["hosts"].items():
            print(f"  clock offset {name}: {info['clock_offset_s'] * 1e6:+8.1f} us "
                  f"(+- {info['clock_offset_uncertainty_s'] * 1e6:.0f} us; true offset 0)")
        for n in (int(x) for x in args.ready.split(",") if x):
            if n == 6:
                ready = three["metrics"]["startup_s"]
            else:
                side = {25: (5, 5), 50: (10, 5), 100: (10, 10)}[n]
                grid = grid_scenario(side[0], rows=side[1], duration=2.0)
                config = work / f"grid-{n}.yaml"
                config.write_text(yaml.safe_dump(scenario_to_dict(grid)))
                ready = over_hosts(net, config, work / f"grid-{n}")["metrics"]["startup_s"]
            print(f"  {n:3d} robots over 3 hosts: ready {ready:.2f} s after `fleet run --hosts`")
    print(f"(run folders in {work})")


if __name__ == "__main__":
    main()
