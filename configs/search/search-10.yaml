# fleet search: the cheapest fault schedule that makes two robots of the paper's 10-agent
# formation touch (no_collision: its robustness is the smallest gap between two bodies, m).
# The budget is chosen tight, so that uniform random search needs many runs to break it: at
# most 3 network faults on neighbour states (latency, loss, stale velocity, duplication; no
# process faults: freezing one robot alone breaks it in a few draws, its body stands in the
# others' way), windows inside [10, 50] s of a 60 s run (shortened from the paper's 180 s so a
# run takes ~0.15 s). What breaks it is a long, large latency on many robots at once, a small
# corner of the budget: random search found none in 150 runs for 4 seeds of 4 (bench/search.py,
# docs/results.md), TPE learns its way there.
#
#   fleet search configs/search/search-10.yaml                   # TPE, the default
#   fleet search configs/search/search-10.yaml --optimizer random
#   python bench/search.py --seeds 5 --runs 300                       # guided against random
#
# An experiment file with a search: section (configs/search/ holds the search files); the
# counterexample.yaml a search writes has no search: section and runs with fleet experiment.
name: search-10
base: ../paper-10-agents.yaml
engine: sim
set: {duration: 60}
search:
  property: no_collision
  optimizer: tpe
  runs: 300
  seed: 0
  budget:
    max_operations: 3
    window: [10, 50]
    models:
      latency: [0, 2500]
      loss: [0, 0.9]
      stale_velocity: [0, 100]
      duplication: [0, 1]
