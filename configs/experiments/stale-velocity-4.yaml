# Neighbour velocities k steps older than the paper's one step, on the 4-agent case: how the
# formation's lag grows with k.
name: stale-velocity-4
base: ../paper-4-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
faults:
  - {model: stale_velocity, steps: "${k}", kinds: [state]}
sweep: {k: [0, 1, 2, 4, 8, 16, 32]}
magnitude: k
metrics: [final_formation_spread, leader_tracking_error_final, max_dv, velocity_jumps]
