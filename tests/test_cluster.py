"""Sweeps on a Dask cluster (a small distributed.LocalCluster of 2 worker processes): the same
rows and run folders as the local pool, through the library and `fleet experiment --executor`."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import distributed   # in the test extra, so CI has it

from conftest import CONFIGS, ROOT
from orchestrator.experiments.experiment import load_experiment, run_experiment

SWEEP = f"""
name: small-cluster
base: {CONFIGS / "paper-3-line.yaml"}
engine: sim
set: {{duration: 6}}
faults:
  - {{model: loss, probability: "${{loss}}", kinds: [state], start: 1, stop: 3}}
sweep: {{loss: [0.0, 0.5]}}
repetitions: 2
magnitude: loss
metrics: [final_formation_spread, max_dv]
"""

TIMED = ("run_s", "wall_s", "real_time_factor")
"""What depends on the machine's speed, not on the run."""


def _untimed(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in TIMED}


def _files(folder) -> dict:
    """The run folder's files; metrics.json without its timings, status.json aside (it holds
    when the run finished)."""
    files = {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
             if p.is_file() and p.name not in ("status.json", "metrics.json")}
    files["metrics.json"] = _untimed(json.loads((folder / "metrics.json").read_text()))
    return files


def test_a_sweep_on_a_dask_cluster_equals_the_local_one(tmp_path) -> None:
    path = tmp_path / "exp.yaml"
    path.write_text(SWEEP)
    exp = load_experiment(path)
    local = run_experiment(exp, tmp_path / "local", workers=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        remote = run_experiment(exp, tmp_path / "dask", progress=False,
                                executor=client.get_executor())
        address = cluster.scheduler_address.replace("tcp://", "dask://")
        cli = subprocess.run([sys.executable, "-m", "orchestrator.cli", "experiment",
                              str(path), "--out", str(tmp_path / "cli"), "--executor", address,
                              "--quiet"], cwd=ROOT, capture_output=True, text=True,
                             timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert cli.returncode == 0, cli.stderr
    assert len(local) == 4
    assert [_untimed(row) for row in remote] == [_untimed(row) for row in local]
    tables = [[_untimed(row) for row in csv.DictReader(open(tmp_path / name / "results.csv"))]
              for name in ("local", "dask", "cli")]
    assert tables[0] == tables[1] == tables[2] and len(tables[0]) == 4
    for row in local:        # the run folders came back whole: the same bytes
        label = row["label"]
        expected = _files(tmp_path / "local" / "runs" / label)
        assert "trajectory.npz" in expected
        assert _files(tmp_path / "dask" / "runs" / label) == expected
        assert _files(tmp_path / "cli" / "runs" / label) == expected


def test_an_executor_that_is_not_dask_is_refused(tmp_path) -> None:
    path = tmp_path / "exp.yaml"
    path.write_text(SWEEP)
    result = subprocess.run([sys.executable, "-m", "orchestrator.cli", "experiment", str(path),
                             "--out", str(tmp_path / "out"), "--executor", "spark://x:1"],
                            cwd=ROOT, capture_output=True, text=True, timeout=120,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert result.returncode == 2
    assert "--executor: 'spark://x:1' is neither local nor dask://HOST:PORT" in result.stderr


def test_a_worker_without_the_output_folder_sends_the_run_back_whole(tmp_path) -> None:
    from orchestrator.experiments.experiment import _run_spec_anywhere, _unpack_run, expand
    path = tmp_path / "exp.yaml"
    path.write_text(SWEEP)
    exp = load_experiment(path)
    spec = expand(exp)[3]
    local = run_experiment(exp, tmp_path / "local", workers=1, progress=False,
                           only=[spec.label])
    job = (spec, str(tmp_path / "elsewhere"), "sim", exp.check, exp.metrics, False,
           exp.properties, None)        # the baseline made on the worker
    row, files = _run_spec_anywhere(job, str(tmp_path / "not-seen-by-the-worker"))
    assert files is not None and not (tmp_path / "elsewhere").exists()
    _unpack_run(tmp_path / "shipped" / spec.label, files)
    assert _untimed(row) == _untimed(local[0])
    assert _files(tmp_path / "shipped" / spec.label) == _files(
        tmp_path / "local" / "runs" / spec.label)


SEARCH = f"""
name: small-search
base: {CONFIGS / "paper-4-agents.yaml"}
engine: sim
set: {{duration: 8}}
search:
  property: no_collision
  runs: 6
  seed: 3
  optimizer: random
  budget:
    max_operations: 2
    window: [1, 6]
    robots: [r2, r3, r4]
    models: {{latency: [0, 50], loss: [0, 0.3]}}
"""


def _tried(out) -> list[tuple[str, str]]:
    """Every (schedule, robustness) tried; numbered as they finished, which two workers do in
    no fixed order."""
    with open(out / "search.csv", newline="") as f:
        return sorted((row["schedule"], row["robustness"]) for row in csv.DictReader(f))


def test_a_search_on_a_dask_cluster_tries_what_the_local_pool_tries(tmp_path) -> None:
    """Uniform random draws the same schedules in the same order whoever runs them, and the
    engine is deterministic: `fleet search --executor dask://...` gives the local pool's
    search.csv, schedule for schedule."""
    path = tmp_path / "search.yaml"
    path.write_text(SEARCH)
    argv = [sys.executable, "-m", "orchestrator.cli", "search", str(path), "--no-shrink",
            "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    local = subprocess.run(argv + ["--workers", "2", "--out", str(tmp_path / "local")],
                           cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert local.returncode == 0, local.stderr
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        address = cluster.scheduler_address.replace("tcp://", "dask://")
        remote = subprocess.run(argv + ["--executor", address, "--out", str(tmp_path / "dask")],
                                cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert remote.returncode == 0, remote.stderr
    tried = _tried(tmp_path / "local")
    assert len(tried) == 6 and _tried(tmp_path / "dask") == tried
    bad = subprocess.run(argv + ["--executor", "spark://x:1", "--out", str(tmp_path / "x")],
                         cwd=ROOT, capture_output=True, text=True, timeout=60, env=env)
    assert bad.returncode == 2 and "--executor" in bad.stderr, bad.stderr
