# The transition of eq. (42) as printed against the corrected one (docs/decisions.md D2).
name: transition
base: ../paper-4-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
set: {controller.transition: "${transition}"}
sweep: {transition: [continuous, literal]}
magnitude: transition
metrics: [max_dv, max_dw, velocity_jumps, min_clearance]
