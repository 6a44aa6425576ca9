# Bursty (Gilbert-Elliott) loss of neighbour states: bursts of 1/r = 4 messages on average,
# p chosen for a stationary loss p / (p + r) of 0, 10, 20, 40 and 60 %.
name: bursty-loss-sweep
base: ../paper-4-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
set: {duration: 100}
faults:
  - {model: bursty_loss, p: "${p}", r: 0.25, kinds: [state], start: 20, stop: 70}
sweep: {p: [0.0, 0.0278, 0.0625, 0.1667, 0.375]}
repetitions: 3
magnitude: p
metrics: [final_formation_spread, leader_tracking_error_final, min_clearance, max_dv]
