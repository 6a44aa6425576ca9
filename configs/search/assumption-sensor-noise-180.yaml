# docs/results.md, "Where the assumptions break": assumption-sensor-noise.yaml over the paper's whole
# 180 s run, windows inside [10, 170] s, one operation: the 60 s search finds no contact
# because the ones this fault brings come later in the path (past 90 s in the full run).
#
#   fleet search configs/search/assumption-sensor-noise-180.yaml --workers 2
name: assumption-sensor-noise-180
base: ../paper-10-agents.yaml
engine: sim
search:
  property: no_collision
  optimizer: tpe
  runs: 100
  seed: 0
  budget:
    max_operations: 1
    window: [10, 170]
    models:
      sensor_noise: [0, 1]
