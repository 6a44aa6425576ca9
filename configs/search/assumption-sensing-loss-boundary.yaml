# docs/results.md, "Where the assumptions break": perfect sensing. The smallest loss of sensings
# (a robot then acts on its stale pose and obstacle reading) that makes two bodies touch
# (no_collision) in the paper's 10-agent case (180 s, run whole), without sensor noise, bisected
# to 0.05 over 3 seeds (any seed breaking it counts).
#
#   fleet experiment configs/search/assumption-sensing-loss-boundary.yaml --workers 2
name: assumption-sensing-loss-boundary
base: ../paper-10-agents.yaml
engine: sim
faults:
  - {model: sensor, noise_std_m: "${noise_std_m}", kinds: [sense]}
  - {model: loss, probability: "${loss}", kinds: [sense]}
boundary:
  property: no_collision
  magnitude: loss
  range: [0, 1]
  tolerance: 0.05
  swept: {noise_std_m: [0.0]}
  seeds: 3
  rule: any
