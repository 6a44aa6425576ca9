"""Writing a run folder: `trajectory.npz`, `metrics.json`, `scenario.yaml`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from protocol.scenario import Scenario, scenario_to_dict


def write_scenario(out_dir: str | Path, scenario: Scenario) -> Path:
    """The resolved scenario (file plus overrides) as `scenario.yaml`; returns its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "scenario.yaml"
    path.write_text(yaml.safe_dump(scenario_to_dict(scenario), sort_keys=False))
    return path


def write_run(out_dir: str | Path, scenario: Scenario, arrays: dict[str, np.ndarray],
              metrics: dict[str, Any]) -> Path:
    out = Path(out_dir)
    write_scenario(out, scenario)
    np.savez_compressed(out / "trajectory.npz", **arrays)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return out


def read_trajectory(run_dir: str | Path) -> dict[str, np.ndarray]:
    with np.load(Path(run_dir) / "trajectory.npz") as data:
        return {k: data[k] for k in data.files}
