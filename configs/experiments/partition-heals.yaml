# The formation split in two (r1, r2 | r3, r4) from 30 s to 60 s, then healed: states and
# commands across the cut are lost; the checker asks for re-convergence within 40 s.
name: partition-heals
base: ../paper-4-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
set: {duration: 120}
faults:
  - {model: partition, groups: [[r1, r2], [r3, r4]], kinds: [state], start: 30, stop: "${heal}"}
sweep: {heal: [40, 60]}
repetitions: 1
magnitude: heal
check: {reconverge_within: 40}
metrics: [final_formation_spread, leader_tracking_error_final, min_clearance]
