# Independent (Bernoulli) loss of neighbour states, 0-60 %, from t = 20 s to 70 s, on the
# paper's 4-agent case. Lost states are replaced by the newest one the link delivered.
name: loss-sweep
base: ../paper-4-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
set: {duration: 100}
faults:
  - {model: loss, probability: "${loss}", kinds: [state], start: 20, stop: 70}
sweep: {loss: [0.0, 0.1, 0.2, 0.4, 0.6]}
repetitions: 3
magnitude: loss
metrics: [final_formation_spread, leader_tracking_error_final, min_clearance, max_dv]
