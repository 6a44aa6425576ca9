"""Communication and sensing fault models, one module per fault, registered by name, and the
receiving end that applies them.

Each model is seeded and pure: `decide(link, seq, step) -> Delivery` depends only on its
parameters (units in their names) and on (seed, directed link, message sequence number, step).
Faults apply at the receiving end of a link (`state` robot -> robot, `sense` world -> robot,
`cmd` robot -> world). Models: `noop`, `latency`, `loss` (Bernoulli), `bursty_loss`
(Gilbert-Elliott), `duplication`, `reordering`, `partition`, `stale_velocity`, `corruption`,
`sensor` (noise and dropout). A model is one module: a frozen dataclass registered by name
(`faults.base.register`) that decides each message and declares its own lockstep horizon
(`horizon_steps(dt)`: how many steps late a message can arrive). `faults.spec` is where and
when a fault acts, as a scenario lists it; faults/ imports nothing of the rest of the project
(the scenario schema builds on it). `faults.schedule` says what a receiver holds at each
lockstep step, `faults.realtime` is the delay line of realtime runs, `faults.receiving_stage` is the
receiving end every robot and the world put their incoming messages through (the in-process
engine makes the same decisions), and `faults.receiver.SequenceTracker` is the receiver's
deduplication and reorder detection. Process faults (kill, restart, freeze, thaw) are carried
out by the orchestrator's nemesis (`orchestrator.run.nemesis`); experiments and the checker live
in `orchestrator`.
"""

from faults import (bandwidth, corruption, duplication, latency, loss, noop,  # noqa: F401
                    partition, reordering, sensor, stale_velocity)
from faults.base import DELIVER, REGISTRY, Delivery, Link, make  # noqa: F401
