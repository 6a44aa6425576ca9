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
        arrays = {k: data[k] for k in data.files}
    if "live" not in arrays:        # run folders from before `live` was recorded
        arrays["live"] = np.ones(arrays["pose"].shape[:2], dtype=bool)
    return arrays


def read_run(run_dir: str | Path) -> tuple[Scenario, dict[str, np.ndarray]]:
    """The scenario and trajectory of a finished run folder; ScenarioError if it is not one."""
    from protocol.scenario import ScenarioError
    from protocol.scenario_file import load_scenario
    run = Path(run_dir)
    if not (run / "trajectory.npz").is_file():
        raise ScenarioError("", "not a run folder (no trajectory.npz)", str(run))
    return load_scenario(run / "scenario.yaml"), read_trajectory(run)


def write_outputs(run_dir: str | Path, scenario: Scenario, arrays: dict[str, np.ndarray],
                  recording_id: str, *, figures: bool, recording: bool,
                  recording_path: Path | None = None) -> list[Path]:
    """The Rerun recording (`recording.rrd` unless a path is given) and the paper-style figures
    (`figures/`) of a run."""
    out = Path(run_dir)
    written: list[Path] = []
    if recording:
        from orchestrator.recording import write_recording
        path = recording_path or out / "recording.rrd"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_recording(str(path), scenario, arrays, recording_id)
        written.append(path)
    if figures:
        from orchestrator.figures import write_figures
        written += write_figures(scenario, arrays, out / "figures")
    return written
