# Tolerance map of the paper's 10-agent case (180 s, run whole) for no_collision: the smallest
# latency of neighbour states (jitter = latency) at which two bodies touch, for each extra
# staleness of the neighbours' velocities, bisected to 25 ms over 3 seeds (any seed touching
# counts). Collisions are not monotone in the latency (research-10): the boundary is a latency
# that collides with one 25 ms below it that did not, in the probes made; not a guarantee that
# nothing below it collides. docs/results.md, "Tolerance maps: where the formation breaks".
name: boundary-10-collision
base: ../paper-10-agents.yaml
engine: sim
faults:
  - {model: latency, latency_ms: "${latency_ms}", jitter_ms: "${latency_ms}", kinds: [state]}
  - {model: stale_velocity, steps: "${stale_steps}", kinds: [state]}
boundary:
  property: no_collision
  magnitude: latency_ms
  range: [0, 800]
  tolerance: 25
  swept: {stale_steps: [0, 2, 4, 8]}
  seeds: 3
  rule: any
