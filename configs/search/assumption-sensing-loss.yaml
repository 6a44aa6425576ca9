# docs/results.md, "Where the assumptions break": the smallest schedule of one fault model
# that breaks the paper's assumption "sensing is perfect (none lost)" in its 10-agent case: at most 2
# operations of sensing_loss only, windows inside [10, 50] s of a run shortened to 60 s as search-10
# is. Property no_collision (robustness: the smallest gap between two bodies, 0.209 m without
# faults): the tolerance maps already say where formation_holds breaks; this asks whether and
# how the fault alone makes bodies touch.
#
#   fleet search configs/search/assumption-sensing-loss.yaml --workers 2
name: assumption-sensing-loss
base: ../paper-10-agents.yaml
engine: sim
set: {duration: 60}
search:
  property: no_collision
  optimizer: tpe
  runs: 300
  seed: 0
  budget:
    max_operations: 2
    window: [10, 50]
    models:
      sensing_loss: [0, 1]
