"""Delay margins of the followers' consensus: predicted (engine/theory.py) against measured.

    python bench/delay_margin.py [--duration 120] [--max-state-ms 5000] [--workers 2]

For each case (paper-4-agents, paper-10-agents, `fleet generate ring --robots 20`,
`fleet generate grid --robots 16` and `fleet generate ring --robots 40`, default degree 4: the
last one is above the state-latency bound of docs/decisions.md D10) the measurement scenario is the case's
robots, graph and gains with the obstacles removed, the reference held still at m(0) (so no
tracking lag hides or mimics a failure) and the robots started in formation around m(0), each
control point moved 1 cm in a fixed direction: the linear regime the derivation is about. The
command-latency margin is measured again with 5 cm: the unicycle's heading turns by about
(lateral speed / d) over the delay, so a command applied D steps late is rotated by an angle
that grows with the amplitude, and the margin shrinks with it. A latency fault without jitter (whole steps of
dt) delays either the command links (`kinds: [cmd]`: a robot's own state and its neighbours'
equally old, the Olfati-Saber & Murray case) or the state links (`kinds: [state]`: neighbours
only). The run is `engine.runner.simulate`, `fleet sim`'s engine.

Fails to converge: the envelope (largest value per 5 s window) of the virtual agents' RMS
deviation from their targets grows over the second half of the run (a least-squares slope of
its logarithm above 0), and is above `FLOOR_M` at the end. The margin is the smallest latency, in
steps, that fails, bisected to one step; the state-link sweep first tries its largest latency
and reports "none" if that converges, except where the exact margin is short (ring-40): there
every latency from 0 steps up is tried in turn.

Prints the table of docs/results.md ("Delay margin: predicted and measured"); 395 s on 2
workers with the machine's load at 3.5, 107 s for the first four cases on a quiet machine.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from engine import theory  # noqa: E402
from engine.runner import simulate  # noqa: E402
from protocol.scenario.generators import GeneratorSpec, generate  # noqa: E402
from protocol.scenario.loading import load_scenario  # noqa: E402
from protocol.scenario.parse import parse_scenario  # noqa: E402
from protocol.scenario.serialise import scenario_to_dict  # noqa: E402
from protocol.scenario.spec import Scenario  # noqa: E402
from model.reference import evaluate as reference_at  # noqa: E402

START_OFFSET_M = (0.01, 0.05)
"""The start offsets [m]: the linear regime, and one where the heading's turn over the delay
matters."""
WINDOW_S = 5.0
FLOOR_M = 1e-9
"""A growing envelope counts only above this [m]: far above rounding noise (about 1e-14 m at
metres), far below any start offset; an unstable mode excited only by the transient's remains
can be this small after 120 s (ring-40 at 1 step of state latency: 6e-6 m)."""


def cases() -> dict[str, Scenario]:
    """The four cases as they ship or generate (`fleet generate SHAPE --robots N`)."""
    return {
        "paper-4-agents": load_scenario(ROOT / "configs" / "paper-4-agents.yaml", []),
        "paper-10-agents": load_scenario(ROOT / "configs" / "paper-10-agents.yaml", []),
        "ring-20": parse_scenario(generate(GeneratorSpec("ring", 20)), "ring-20"),
        "grid-16": parse_scenario(generate(GeneratorSpec("grid", 16)), "grid-16"),
        "ring-40": parse_scenario(generate(GeneratorSpec("ring", 40)), "ring-40"),
    }


def measuring(s: Scenario, duration: float, offset_m: float) -> dict[str, Any]:
    """The case as plain scenario data: no obstacles, m(t) held at m(0), every robot started
    with its control point in formation around m(0) (heading as configured), moved by
    `offset_m` in a fixed direction per robot."""
    data = scenario_to_dict(s)
    m0, _ = reference_at(s.reference, 0.0)
    data["reference"] = {"kind": "constant", "point": [float(m0[0]), float(m0[1])]}
    data["obstacles"] = []
    data["duration"] = duration
    data["name"] = f"{s.name}-delay-margin"
    z_leader = s.robots[s.index_of(s.leader)].z
    d = s.control_point_distance
    for i, robot in enumerate(data["robots"]):
        heading = robot["pose"][2]
        alpha_x = m0[0] - z_leader[0] + robot["z"][0] + offset_m * math.cos(2.4 * i)
        alpha_y = m0[1] - z_leader[1] + robot["z"][1] + offset_m * math.sin(2.4 * i)
        robot["pose"] = [alpha_x - d * math.cos(heading), alpha_y - d * math.sin(heading),
                         heading]
    return data


def with_latency(data: dict[str, Any], kind: str, steps: int) -> Scenario:
    run = dict(data)
    run["faults"] = [] if steps == 0 else [
        {"model": "latency", "latency_ms": steps * data["dt"] * 1000.0, "jitter_ms": 0,
         "kinds": [kind]}]
    return parse_scenario(run, f"{data['name']} {kind} {steps}")


def growth_per_s(s: Scenario) -> tuple[float, float]:
    """(slope of log envelope over the second half [1/s], final envelope [m]) of one run."""
    traj = simulate(s, record_every=1)
    leader = s.index_of(s.leader)
    z_leader = np.asarray(s.robots[leader].z)
    deviation = traj.alpha_v - (traj.reference - z_leader)[:, None, :]
    rms = np.sqrt(np.mean(np.sum(deviation ** 2, axis=-1), axis=-1))
    if not np.all(np.isfinite(rms)):
        return math.inf, math.inf
    per = max(1, int(round(WINDOW_S / s.dt)))
    windows = len(rms) // per
    envelope = rms[:windows * per].reshape(windows, per).max(axis=1)
    half = envelope[windows // 2:]
    t = (np.arange(len(half)) + 0.5) * WINDOW_S
    slope = float(np.polyfit(t, np.log(np.maximum(half, 1e-300)), 1)[0])
    return slope, float(envelope[-1])


def fails(data: dict[str, Any], kind: str, steps: int) -> bool:
    slope, final = growth_per_s(with_latency(data, kind, steps))
    return slope > 0.0 and final > FLOOR_M


def bisect_margin(data: dict[str, Any], kind: str, low: int, high: int) -> int | None:
    """The smallest failing latency in (low, high] steps (low converges), None if high does."""
    if not fails(data, kind, high):
        return None
    while high - low > 1:
        middle = (low + high) // 2
        if fails(data, kind, middle):
            high = middle
        else:
            low = middle
    return high


@dataclass(frozen=True)
class Row:
    case: str
    robots: int
    prediction: theory.Prediction
    cmd_exact_steps: int | None
    cmd_measured_steps: int | None
    cmd_measured_large_steps: int | None
    state_exact_steps: int | None
    state_measured_steps: int | None
    state_max_steps: int
    seconds: float


def measure(name: str, s: Scenario, duration: float, max_state_steps: int) -> Row:
    start = time.perf_counter()
    p = theory.predict(s)
    law = theory.LinearLaw.from_scenario(s)
    cmd_exact = theory.discrete_margin_steps(law, "cmd", 4 * p.leader_steps[1])
    state_exact = theory.discrete_margin_steps(law, "state", 16)
    guess = cmd_exact or p.leader_steps[1]
    (small_m, large_m) = START_OFFSET_M
    small, large = measuring(s, duration, small_m), measuring(s, duration, large_m)
    cmd_measured = bisect_margin(small, "cmd", guess // 2, 2 * guess)
    cmd_large = bisect_margin(large, "cmd", guess // 4, 2 * guess)
    if state_exact is None:
        state_measured = bisect_margin(small, "state", 0, max_state_steps)
    else:                   # a short margin: the first failing latency, step by step
        max_state_steps = state_exact + 2
        state_measured = next((d for d in range(max_state_steps + 1)
                               if fails(small, "state", d)), None)
    return Row(name, len(s.robots), p, cmd_exact, cmd_measured, cmd_large, state_exact,
               state_measured, max_state_steps, time.perf_counter() - start)


def _steps(steps: int | None, dt: float, none: str) -> str:
    return none if steps is None else f"{steps} ({steps * dt * 1000:.0f} ms)"


def table(rows: list[Row]) -> str:
    lines = ["| case | N | lambda_max(L) | tau* = pi/(2k lambda_max) | grounded tau* | "
             "leader loop | cmd latency: exact discrete | measured, 1 cm | 5 cm | rho(P) / bound | "
             "state latency: exact discrete (to 16) | measured | run s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p = r.prediction
        ms = 1000.0
        lines.append(
            f"| {r.case} | {r.robots} | {p.lambda_max:.3f} | {p.tau_star_s * ms:.0f} ms | "
            f"{p.tau_star_grounded_s * ms:.0f} ms | {p.leader_steps[0]}-{p.leader_steps[1]} "
            f"steps | {_steps(r.cmd_exact_steps, p.dt, 'none')} | "
            f"{_steps(r.cmd_measured_steps, p.dt, 'none')} | "
            f"{_steps(r.cmd_measured_large_steps, p.dt, 'none')} | "
            f"{p.averaging_radius:.4f} / {p.averaging_bound:.4f} | "
            f"{_steps(r.state_exact_steps, p.dt, 'none')} | "
            f"{_steps(r.state_measured_steps, p.dt, f'none to {r.state_max_steps}')} | "
            f"{r.seconds:.0f} |")
    return "\n".join(lines)


def _measure_case(job: tuple[str, float, float]) -> Row:
    name, duration, max_state_ms = job
    s = cases()[name]
    return measure(name, s, duration, int(round(max_state_ms / 1000.0 / s.dt)))


def run(duration: float = 120.0, max_state_ms: float = 5000.0, only: tuple[str, ...] = (),
        workers: int = 2) -> list[Row]:
    """Every case (or `only` those), `workers` cases at a time in processes of their own."""
    from concurrent.futures import ProcessPoolExecutor
    names = [name for name in cases() if not only or name in only]
    jobs = [(name, duration, max_state_ms) for name in names]
    if workers <= 1:
        return [_measure_case(job) for job in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_measure_case, jobs))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=120.0, metavar="S")
    parser.add_argument("--max-state-ms", type=float, default=5000.0, metavar="MS")
    parser.add_argument("--only", nargs="*", default=[], metavar="CASE")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    start = time.perf_counter()
    rows = run(args.duration, args.max_state_ms, tuple(args.only), args.workers)
    print(table(rows))
    print(f"total {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
