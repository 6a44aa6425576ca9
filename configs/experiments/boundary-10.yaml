# Tolerance map of the paper's 10-agent case (180 s, run whole): the smallest latency of
# neighbour states (jitter = latency: each message delayed U(0, 2 L), as in research-10) that
# breaks formation_holds, for each loss of neighbour states, bisected to 2.5 ms over 3 seeds
# (any seed breaking it counts). docs/results.md, "Tolerance maps: where the formation breaks".
name: boundary-10
base: ../paper-10-agents.yaml
engine: sim
faults:
  - {model: latency, latency_ms: "${latency_ms}", jitter_ms: "${latency_ms}", kinds: [state]}
  - {model: loss, probability: "${loss}", kinds: [state]}
boundary:
  property: formation_holds
  magnitude: latency_ms
  range: [0, 80]
  tolerance: 2.5
  swept: {loss: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]}
  seeds: 3
  rule: any
