"""Communication and sensing fault models, one module per fault, registered by name.

Each model is seeded and pure: `decide(link, seq, step) -> Delivery` depends only on its
parameters (units in their names) and on (seed, directed link, message sequence number, step).
Faults apply at the receiving end of a link (`state` robot -> robot, `sense` world -> robot,
`cmd` robot -> world). Models: `noop`, `latency`, `loss` (Bernoulli), `bursty_loss`
(Gilbert-Elliott), `duplication`, `reordering`, `partition`, `stale_velocity`, `corruption`,
`sensor` (noise and dropout). `faults.receiver.SequenceTracker` is the receiver's
deduplication and reorder detection.

Not yet here (issue 4): the transport shim that applies these decisions in the fleet and the
in-process engine, process faults (kill, stop, restart), experiments and the checker.
"""

from faults import (corruption, duplication, latency, loss, noop, partition,  # noqa: F401
                    reordering, sensor, stale_velocity)
from faults.base import DELIVER, REGISTRY, Delivery, Link, make  # noqa: F401
