"""Where the world's step spends its time, phase by phase (`stats/world.json`:
`timing.phases_us_per_step`).

A lockstep step is a chain: the world sends every sensing, each robot answers, the last
command completes the step. What the world does in that chain, per step:

- `faults` (`World.head`): the process faults due and the bodies' poses, with whatever the
  clock waits for there: a hold, a pace, a realtime tick;
- `sense`: control points, clearance and sensing (the compiled kernel, the trajectory's rows);
- `publish`: every robot's sensing encoded and put;
- `receive`: a command's bytes checked and decoded (`protocol.wire.messages.RunCodec`);
- `admit`: the admission, the receiving stage and the bookkeeping around one command;
- `record`: a command written into the trajectory;
- `apply` (`World.tail`): the step's commands saturated and integrated;
- `sinks`: the journal, frames, progress (`world.sinks`).

`waiting` is the rest of the loop's wall time: the world waiting for the robots. The phases
are wall time in whichever thread did them (Zenoh's, where it delivers, or the world's own);
the loop's CPU time beyond their sum is Zenoh's own work and the wake-ups. A phase costs two
`perf_counter` calls (about 0.1 us), per step or per command.
"""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass
class StepPhases:
    """Seconds spent in each phase over the run (see the module's docstring)."""

    faults: float = 0.0
    sense: float = 0.0
    publish: float = 0.0
    receive: float = 0.0
    admit: float = 0.0
    record: float = 0.0
    apply: float = 0.0
    sinks: float = 0.0

    def report(self, wall_s: float, steps: int) -> dict[str, float]:
        """Each phase and `waiting` in microseconds per step."""
        per_step = 1e6 / max(1, steps)
        spent = {f.name: getattr(self, f.name) * per_step for f in fields(self)}
        work = sum(getattr(self, f.name) for f in fields(self))
        return {**spent, "waiting": max(0.0, wall_s - work) * per_step}
