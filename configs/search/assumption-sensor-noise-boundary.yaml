# docs/results.md, "Where the assumptions break": perfect sensing. The smallest Gaussian noise
# on the range readings (the sensed obstacle offset, per coordinate) that makes two bodies touch
# (no_collision) in the paper's 10-agent case (180 s, run whole), without and with half the
# sensings lost (stale pose and reading), bisected to 0.025 m over 3 seeds (any seed breaking it
# counts). A boundary: file kept beside the searches of the same section.
#
#   fleet experiment configs/search/assumption-sensor-noise-boundary.yaml --workers 2
name: assumption-sensor-noise-boundary
base: ../paper-10-agents.yaml
engine: sim
faults:
  - {model: sensor, noise_std_m: "${noise_std_m}", kinds: [sense]}
  - {model: loss, probability: "${loss}", kinds: [sense]}
boundary:
  property: no_collision
  magnitude: noise_std_m
  range: [0, 0.4]
  tolerance: 0.025
  swept: {loss: [0.0, 0.5]}
  seeds: 3
  rule: any
