"""The fault-free baseline: what a scenario does without its faults and process events.

Every checker property is judged against it (orchestrator/experiments/checker.py): the paper's
10-agent case dips 0.119 m inside a security circle, turns with a |dv|/dt of 6.7 m/s^2 at
t = 136 s and spreads its formation to 0.85 m while it passes the obstacles, all without any
fault; a property that held a faulty run to the textbook bounds (clearance >= 0, 2 m/s^2,
0.05 m) would fail the fault-free run as well, and a sweep would then report every run failed.

`Baseline` is one record per scenario-without-faults, made from one run of `fleet sim`'s
engine (equal bit for bit to the lockstep fleet): the smallest clearance, the worst |dv|/dt of
the applied commands after start-up and the formation spread at every step. `fault_free(s)`
is that scenario: `s` with no faults and no process events, and its `seed` set to 0 (the seed
draws only the faults, so every repetition of a sweep shares one baseline unless its range
finder's noise differs: `sensing.seed` is kept).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np

from protocol.scenario.serialise import scenario_to_dict
from protocol.scenario.spec import Scenario


@dataclass(frozen=True)
class Baseline:
    min_clearance: float | None
    """The smallest distance to an obstacle or robot minus its security distance [m]."""
    worst_accel: float
    """The largest |dv| / dt of the applied commands after `metrics.startup_window` [m/s^2]."""
    t: np.ndarray
    """[T] sim time of each step [s]."""
    spread: np.ndarray
    """[T] formation spread: the largest distance of a virtual agent from their mean [m]."""

    def spread_envelope(self, window_s: float) -> np.ndarray:
        """[T] the largest spread within `window_s` either side of each step [m]: what a run
        whose manoeuvres come a little earlier or later than the baseline's may reach."""
        if self.spread.size < 2:
            return self.spread.copy()
        from scipy.ndimage import maximum_filter1d
        dt = float(self.t[1] - self.t[0])
        return maximum_filter1d(self.spread, size=2 * int(round(window_s / dt)) + 1,
                                mode="nearest")


def formation_spread(alpha_v: np.ndarray, live: np.ndarray | None = None) -> np.ndarray:
    """[T] largest distance of a virtual agent from the virtual centre [m], of the robots
    `live` [T,N] (bool) at each step where given: a robot the world has lost (killed, frozen)
    is no part of the formation until it is back (0 at a step without a live robot)."""
    if live is None or bool(np.all(live)):
        centre = alpha_v.mean(axis=1, keepdims=True)
        return np.sqrt(((alpha_v - centre) ** 2).sum(-1)).max(axis=1)
    mask = np.asarray(live, dtype=bool)[..., None]
    count = np.maximum(mask.sum(axis=1, keepdims=True), 1)
    centre = np.where(mask, alpha_v, 0.0).sum(axis=1, keepdims=True) / count
    distance = np.sqrt(((alpha_v - centre) ** 2).sum(-1))
    return np.where(mask[..., 0], distance, 0.0).max(axis=1)


def worst_accel_after_startup(s: Scenario, arrays: dict[str, np.ndarray]) -> float:
    t = arrays["t"]
    applied = arrays.get("cmd_applied", arrays["cmd"])
    after = t[:-1] >= s.metrics.startup_window
    accel = np.abs(np.diff(applied[..., 0], axis=0))[after] / s.dt
    return float(accel.max(initial=0.0))


def baseline_of(s: Scenario, arrays: dict[str, np.ndarray]) -> Baseline:
    """The baseline record of a fault-free run's trajectory arrays."""
    clearance = arrays["clearance"]
    return Baseline(float(clearance.min()) if clearance.size else None,
                    worst_accel_after_startup(s, arrays), np.asarray(arrays["t"], dtype=float),
                    formation_spread(arrays["alpha_v"]))


def fault_free(s: Scenario) -> Scenario:
    """`s` without its faults and process events (and seed 0: it draws only the faults)."""
    return dataclasses.replace(s, faults=(), process_events=(), seed=0)


def baseline_key(s: Scenario) -> str:
    """One key per distinct fault-free scenario (a repetition's seed does not change it)."""
    return json.dumps(scenario_to_dict(fault_free(s)), sort_keys=True)


_CACHE: dict[str, Baseline] = {}
"""Baselines made in this process, by `baseline_key`."""


def fault_free_baseline(s: Scenario) -> Baseline:
    """The baseline of `s`: one `fleet sim` run of `fault_free(s)`, once per process."""
    key = baseline_key(s)
    if key not in _CACHE:
        from engine.runner import simulate
        plain = fault_free(s)
        _CACHE[key] = baseline_of(plain, simulate(plain).arrays())
    return _CACHE[key]
