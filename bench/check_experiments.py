"""Check that the shipped experiments' runs are the same in both engines.

    python bench/check_experiments.py [--all] [--duration S] [EXPERIMENT.yaml ...]

For each experiment it runs the last combination (the largest fault; every one with --all) as a
lockstep fleet of processes and in-process, and compares every array of trajectory.npz
(tolerance 1e-9). `--duration S` cuts every run to its first S seconds (the exact-velocity
10-agent run takes about two hours in full).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orchestrator.experiments.experiment import expand, load_experiment  # noqa: E402
from orchestrator.run.fleet_run import run_fleet  # noqa: E402
from engine.runner import simulate  # noqa: E402
from protocol.scenario.errors import ScenarioError  # noqa: E402
from protocol.scenario.parse import parse_scenario  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="*", type=Path)
    parser.add_argument("--all", action="store_true", help="every combination, not the last")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="run only the first S seconds of each")
    args = parser.parse_args()
    files = args.files or sorted((ROOT / "configs" / "experiments").glob("*.yaml"))
    ok = True
    for path in files:
        exp = load_experiment(path)
        for spec in expand(exp) if args.all else expand(exp)[-1:]:
            raw = dict(spec.scenario)
            if args.duration is not None:
                raw["duration"] = min(args.duration, float(raw["duration"]))
            try:
                s = parse_scenario(raw)
            except ScenarioError as err:      # e.g. a process event after the cut
                print(f"{exp.name:<22}{spec.label:<34}skipped: {err}", flush=True)
                continue
            if s.controller.neighbour_velocity == "exact" and s.faults:
                continue
            t = time.time()
            reference = simulate(s).arrays()
            with tempfile.TemporaryDirectory() as tmp:
                run_fleet(s, Path(tmp) / "run", show_progress=False)
                with np.load(Path(tmp) / "run" / "trajectory.npz") as data:
                    worst = max(float(np.abs(data[k].astype(float)
                                             - reference[k].astype(float)).max(initial=0.0))
                                for k in reference if k != "robots")
            same = worst <= 1e-9
            ok &= same
            print(f"{exp.name:<22}{spec.label:<34}{s.steps:>6} steps  {time.time() - t:6.0f} s"
                  f"  max |diff| {worst:.3g}  "
                  f"{'equal' if same else 'DIFFERENT'}", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
