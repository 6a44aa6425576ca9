"""Wall time of a fault sweep of the 10-agent case: the local pool against a Dask cluster.

    python bench/sweep.py [--repetitions 20] [--workers 2]

The sweep: paper-10-agents (180 s, 7200 steps) with Bernoulli loss of neighbour states from 20
to 120 s at 10 / 30 / 50 %, `--repetitions` seeds each (60 runs by default), engine sim. It is
run twice, each in a fresh output folder: with `--workers` local processes, then through a
`distributed.LocalCluster` of as many single-threaded worker processes (the cluster's start-up
timed apart). Prints each wall time, their ratio, and whether the two results.csv agree (all
but the run times).
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orchestrator.experiments.experiment import load_experiment, run_experiment  # noqa: E402

SWEEP = """
name: loss-sweep-10
base: {base}
engine: sim
faults:
  - {{model: loss, probability: "${{loss}}", kinds: [state], start: 20, stop: 120}}
sweep: {{loss: [0.1, 0.3, 0.5]}}
repetitions: {repetitions}
magnitude: loss
metrics: [final_formation_spread, leader_tracking_error_final, min_clearance, max_dv]
"""


def _rows(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k != "run_s"} for row in csv.DictReader(open(path))]


def run(repetitions: int = 20, workers: int = 2) -> dict[str, float]:
    import distributed

    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        folder = Path(tmp)
        (folder / "sweep.yaml").write_text(SWEEP.format(
            base=ROOT / "configs" / "paper-10-agents.yaml", repetitions=repetitions))
        exp = load_experiment(folder / "sweep.yaml")
        started = time.perf_counter()
        local = run_experiment(exp, folder / "local", workers=workers, progress=False)
        local_s = time.perf_counter() - started
        print(f"{len(local)} runs, local pool of {workers}: {local_s:.1f} s", flush=True)
        started = time.perf_counter()
        with distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                      processes=True, dashboard_address=None) as cluster, \
                distributed.Client(cluster) as client:
            cluster_start_s = time.perf_counter() - started
            started = time.perf_counter()
            run_experiment(exp, folder / "dask", progress=False, executor=client.get_executor())
            dask_s = time.perf_counter() - started
        print(f"{len(local)} runs, LocalCluster of {workers} workers: {dask_s:.1f} s "
              f"({dask_s / local_s:.2f}x the local pool; the cluster started in "
              f"{cluster_start_s:.1f} s)")
        same = _rows(folder / "local" / "results.csv") == _rows(folder / "dask" / "results.csv")
        print(f"results.csv the same (run times aside): {same}")
    return {"local_s": local_s, "dask_s": dask_s, "cluster_start_s": cluster_start_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repetitions", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    run(args.repetitions, args.workers)


if __name__ == "__main__":
    main()
