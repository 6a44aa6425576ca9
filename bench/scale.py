"""How `fleet sim` grows with the fleet: the whole command, timed from outside.

    python bench/scale.py [--robots 10 100 1000 3000 10000] [--duration 60] [--shape grid]
                          [--record-every 10] [--obstacles 3] [--outputs]
                          [--threads 1 2] [--rounds 3] [--plot docs/figures/scale.png]

For each size it generates a formation (`fleet generate SHAPE --robots N --obstacles 3`,
degree 4, a 5 m circle reference), runs `fleet sim FILE --quiet --no-figures --no-recording
--record-every K` as a child process and prints the wall time of the whole command (start-up,
loading and checking the scenario, stepping, every step's metrics, writing the run folder),
steps per second, the real-time factor of the whole command and of the stepping alone (from
metrics.json), and the child's peak memory (its maximum resident set size). The figures and
the Rerun recording are left out (optional outputs of `fleet sim`); with `--outputs` the command
is the default one (figures and the bounded recording too, every step recorded: the
`--record-every` given is ignored) and the recording's size is printed. With `--plot`, it draws the
real-time factor against the fleet size, with ARGoS's 10,000 wheeled robots at 1.4x real time
beside it.

`--threads 1 2` runs each size with `fleet sim --threads 1`, then `--threads 2`, alternately,
`--rounds` times each (the machine's speed drifts: ratios are fair only within one run), and
then prints each size's median stepping time and whole command per thread count and their
speed-ups over the first count. Without `--threads` the command chooses (`fleet sim`'s default:
one thread per usable core from 2 x `engine.threads.ROBOTS_PER_THREAD` robots).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocol.measured import run_measured  # noqa: E402
from protocol.scenario.generators import GeneratorSpec, generate, scenario_yaml  # noqa: E402

ARGOS_ROBOTS = 10_000
ARGOS_REAL_TIME_FACTOR = 1.4
"""ARGoS (multi-threaded C++, rigid-body physics engines): about 10,000 wheeled robots at 1.4x
real time (Pinciroli et al., Swarm Intelligence 2012)."""


@dataclass(frozen=True)
class Row:
    robots: int
    steps: int
    sim_s: float
    wall_s: float
    stepping_s: float
    peak_rss_mb: float
    collisions: int
    recording_mb: float = 0.0
    threads: int | None = None
    """`fleet sim --threads` (None: its default)"""

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s

    @property
    def stepping_factor(self) -> float:
        return self.sim_s / self.stepping_s


def measure(robots: int, duration: float, shape: str, record_every: int, folder: Path,
            obstacles: int = 3, outputs: bool = False, threads: int | None = None) -> Row:
    spec = GeneratorSpec(shape, robots, obstacles=obstacles, duration=duration, seed=1)
    config = folder / f"{shape}-{robots}.yaml"
    config.write_text(scenario_yaml(generate(spec)))
    out = folder / f"run-{robots}"
    if out.exists():                         # a fresh run folder each time
        shutil.rmtree(out)
    command = [sys.executable, "-m", "orchestrator.cli", "sim", str(config), "--out", str(out),
               "--quiet"]
    if not outputs:
        command += ["--no-figures", "--no-recording", "--record-every", str(record_every)]
    if threads is not None:
        command += ["--threads", str(threads)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    measured = run_measured(command, cwd=folder, env=env)   # the peak of the run, not of this
    if measured.returncode != 0:
        raise SystemExit(f"fleet sim of {robots} robots failed: {measured.stderr}")
    metrics = json.loads((out / "metrics.json").read_text())
    recording = out / "recording.rrd"
    return Row(robots, metrics["steps"], metrics["sim_time_s"], measured.wall_s, metrics["wall_s"],
               measured.peak_bytes / 2**20, metrics["collisions"],
               recording.stat().st_size / 1e6 if recording.exists() else 0.0, threads)


def plot(rows: list[Row], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    n = [r.robots for r in rows]
    ax.loglog(n, [r.real_time_factor for r in rows], "o-", label="fleet sim, whole command")
    ax.loglog(n, [r.stepping_factor for r in rows], "s--", alpha=0.6,
              label="fleet sim, stepping only")
    ax.loglog([ARGOS_ROBOTS], [ARGOS_REAL_TIME_FACTOR], "*", markersize=14,
              label="ARGoS (C++, threads, physics): as published, not measured here")
    ax.annotate("ARGoS, ~10,000 wheeled robots:\nPinciroli et al., Swarm Intelligence 2012,\n"
                "on the authors' machine", (ARGOS_ROBOTS, ARGOS_REAL_TIME_FACTOR),
                xytext=(-30, 2), textcoords="offset points", ha="right", va="center", fontsize=7,
                color="dimgrey", arrowprops={"arrowstyle": "-", "color": "lightgrey"})
    ax.axhline(1.0, color="grey", lw=0.8)
    ax.text(n[0], 1.08, "real time", color="grey", fontsize=8)
    ax.set_xlabel("robots")
    ax.set_ylabel("real-time factor (simulated s / wall s)")
    ax.set_title("fleet sim: unicycle kinematics + ideal range sensing, 2 cores", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    # below the axes, where no point can be: inside, it sat on the curves at some sizes
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1,
              frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, pil_kwargs={"compress_level": 1})


def run(robots: tuple[int, ...] = (10, 100, 1000, 3000, 10_000), duration: float = 60.0,
        shape: str = "grid", record_every: int = 10, plot_path: Path | None = None,
        obstacles: int = 3, outputs: bool = False, threads: tuple[int, ...] = (),
        rounds: int = 1) -> list[Row]:
    rows = []
    what = "default outputs (figures, bounded recording)" if outputs else \
        f"--no-figures --no-recording --record-every {record_every}"
    print(f"fleet sim of a generated {shape} formation (degree 4, {obstacles} columns, 5 m "
          f"circle), {duration:g} s at dt 25 ms, {what}; whole command timed")
    print(f"{'robots':>7} {'threads':>7} {'steps':>6} {'wall s':>8} {'steps/s':>8} "
          f"{'x real time':>12} {'stepping s':>10} {'stepping x':>11} {'peak MB':>8} "
          f"{'collisions':>10}" + (f" {'recording MB':>12}" if outputs else ""))
    counts: tuple[int | None, ...] = threads or (None,)
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        for n in robots:
            for _ in range(rounds):
                for count in counts:
                    row = measure(n, duration, shape, record_every, Path(tmp), obstacles,
                                  outputs, count)
                    rows.append(row)
                    print(f"{row.robots:>7} {count or 'auto':>7} {row.steps:>6} "
                          f"{row.wall_s:>8.2f} {row.steps / row.wall_s:>8.0f} "
                          f"{row.real_time_factor:>12.1f} {row.stepping_s:>10.3f} "
                          f"{row.stepping_factor:>11.1f} {row.peak_rss_mb:>8.0f} "
                          f"{row.collisions:>10}"
                          + (f" {row.recording_mb:>12.1f}" if outputs else ""), flush=True)
    if len(threads) > 1:
        print_speed_ups(rows, threads)
    if plot_path is not None:
        plot(rows, plot_path)
        print(f"wrote {plot_path}")
    return rows


def print_speed_ups(rows: list[Row], threads: tuple[int, ...]) -> None:
    """Each size's medians per thread count, and their speed-ups over the first count."""
    print(f"\nmedians; speed-up over {threads[0]} thread(s)")
    print(f"{'robots':>7} {'threads':>7} {'stepping s':>10} {'speed-up':>9} {'wall s':>8} "
          f"{'speed-up':>9} {'x real time':>12}")
    for n in dict.fromkeys(r.robots for r in rows):
        base = None
        for count in threads:
            mine = [r for r in rows if r.robots == n and r.threads == count]
            stepping = statistics.median(r.stepping_s for r in mine)
            wall = statistics.median(r.wall_s for r in mine)
            base = base or (stepping, wall)
            print(f"{n:>7} {count:>7} {stepping:>10.3f} {base[0] / stepping:>8.2f}x "
                  f"{wall:>8.2f} {base[1] / wall:>8.2f}x {mine[0].sim_s / wall:>12.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[10, 100, 1000, 3000, 10_000])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--shape", choices=("grid", "ring", "random-geometric", "shape"),
                        default="grid")
    parser.add_argument("--record-every", type=int, default=10)
    parser.add_argument("--obstacles", type=int, default=3)
    parser.add_argument("--outputs", action="store_true",
                        help="the default command: figures and the bounded recording too")
    parser.add_argument("--threads", type=int, nargs="+", default=[],
                        help="fleet sim --threads of each run, taken in turn (default: its own "
                             "choice)")
    parser.add_argument("--rounds", type=int, default=1,
                        help="runs of each size (and thread count)")
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args()
    run(tuple(args.robots), args.duration, args.shape, args.record_every, args.plot,
        args.obstacles, args.outputs, tuple(args.threads), args.rounds)


if __name__ == "__main__":
    main()
