# The other cut of boundary-10's map: the smallest loss of neighbour states that breaks
# formation_holds in the paper's 10-agent case (180 s, run whole), for each latency (jitter =
# latency), bisected to 2 % over 3 seeds (any seed breaking it counts). docs/results.md,
# "Tolerance maps: where the formation breaks".
name: boundary-10-loss
base: ../paper-10-agents.yaml
engine: sim
faults:
  - {model: latency, latency_ms: "${latency_ms}", jitter_ms: "${latency_ms}", kinds: [state]}
  - {model: loss, probability: "${loss}", kinds: [state]}
boundary:
  property: formation_holds
  magnitude: loss
  range: [0, 0.64]
  tolerance: 0.02
  swept: {latency_ms: [0, 5, 10, 15]}
  seeds: 3
  rule: any
