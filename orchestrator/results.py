"""Writing a run folder: `trajectory.npz`, `metrics.json`, `scenario.yaml`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from protocol.scenario import Scenario, scenario_to_dict


def write_run(out_dir: str | Path, scenario: Scenario, arrays: dict[str, np.ndarray],
              metrics: dict[str, Any]) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "trajectory.npz", **arrays)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    (out / "scenario.yaml").write_text(yaml.safe_dump(scenario_to_dict(scenario),
                                                      sort_keys=False))
    return out


def read_trajectory(run_dir: str | Path) -> dict[str, np.ndarray]:
    with np.load(Path(run_dir) / "trajectory.npz") as data:
        return {k: data[k] for k in data.files}
