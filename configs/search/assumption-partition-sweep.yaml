# docs/results.md, "Where the assumptions break": a connected graph. The 10-agent case (180 s)
# with the leader's right subtree (r3, r6, r9, r10: a component without the leader, which D10
# says coasts at the velocity it had at the cut) cut off from the rest at 20 s on state links
# (robot to robot; a robot's commands to the world still go through), healed after 5 to 160 s; the
# partition draws nothing random, so one run per length.
#
#   fleet experiment configs/search/assumption-partition-sweep.yaml --workers 2
name: assumption-partition-sweep
base: ../paper-10-agents.yaml
engine: sim
faults:
  - {model: partition, groups: [[r1, r2, r4, r5, r7, r8], [r3, r6, r9, r10]], kinds: [state],
     start: 20, stop: "${stop}"}
sweep: {stop: [25, 30, 40, 60, 100, 180]}
repetitions: 1
magnitude: stop
check: {reconverge_within: 40}
metrics: [final_formation_spread, min_clearance, collisions]
