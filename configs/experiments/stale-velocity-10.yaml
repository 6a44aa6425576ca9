# The same on the 10-agent case.
name: stale-velocity-10
base: ../paper-10-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
faults:
  - {model: stale_velocity, steps: "${k}", kinds: [state]}
sweep: {k: [0, 1, 2, 4, 8, 16, 32]}
magnitude: k
metrics: [final_formation_spread, leader_tracking_error_final, max_dv, velocity_jumps]
