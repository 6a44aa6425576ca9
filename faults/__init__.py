"""Communication and process fault models (not implemented yet).

One module per fault, registered by name, seeded and pure: a decision function of
(seed, directed link, message sequence or step). Planned models: latency with jitter, Bernoulli
and Gilbert-Elliott loss, duplication, reordering, partitions, stale neighbour velocity,
corruption and sensor faults, plus a no-op fault. Both the Zenoh transport shim and the
in-process reference engine will apply the same decisions.
"""
