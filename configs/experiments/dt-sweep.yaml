# Sampling period 5-100 ms with the formation starting 5 m from its reference and no actuator
# limits: where the control-point law breaks down (it needs |omega| dt << 1: docs/decisions.md D8).
name: dt-sweep
base: ../paper-4-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
set: {duration: 60, dt: "${dt}", reference.center: [5.0, 0.0], obstacles: []}
sweep: {dt: [0.005, 0.01, 0.025, 0.05, 0.1]}
magnitude: dt
metrics: [final_formation_spread, leader_tracking_error_final, max_omega_dt, max_dw]
