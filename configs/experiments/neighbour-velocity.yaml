# The paper's one-step-delayed neighbour velocity against exact velocities (docs/decisions.md D5).
name: neighbour-velocity
base: ../paper-10-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
set: {controller.neighbour_velocity: "${velocity}"}
sweep: {velocity: [delayed, exact]}
magnitude: velocity
metrics: [final_formation_spread, leader_tracking_error_final, max_dv, max_dw]
