# Tolerance map of the paper's 4-agent case: the smallest latency of neighbour states (jitter =
# latency: each message delayed U(0, 2 L)) that breaks formation_holds, for each loss of
# neighbour states, bisected to 10 ms over 3 seeds (docs/results.md, "Tolerance maps: where
# the formation breaks"). Run whole (200 s).
name: boundary-4
base: ../paper-4-agents.yaml
engine: sim
faults:
  - {model: latency, latency_ms: "${latency_ms}", jitter_ms: "${latency_ms}", kinds: [state]}
  - {model: loss, probability: "${loss}", kinds: [state]}
boundary:
  property: formation_holds
  magnitude: latency_ms
  range: [0, 640]
  tolerance: 10
  swept: {loss: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]}
  seeds: 3
  rule: any
