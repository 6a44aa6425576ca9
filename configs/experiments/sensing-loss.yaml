# Lost sensing (world -> robot): a robot whose sensing is lost measures with the newest one it
# got, so both its pose and its obstacle reading are stale. 0-80 % on the 10-agent case.
name: sensing-loss
base: ../paper-10-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
faults:
  - {model: loss, probability: "${loss}", kinds: [sense]}
sweep: {loss: [0.0, 0.2, 0.5, 0.8]}
repetitions: 3
magnitude: loss
metrics: [min_clearance, collisions, final_formation_spread, max_dv]
