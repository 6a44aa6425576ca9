# Latency of neighbour states, 0-500 ms (whole steps of 25 ms in lockstep), all run long. The
# jitter is one step either way (a message is delayed latency +- 25 ms, rounded to steps), so
# the seeds differ; a jitter under half a step would round to the same delay every time and
# make the three repetitions one run three times.
name: latency-sweep
base: ../paper-4-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
set: {duration: 100}
faults:
  - {model: latency, latency_ms: "${latency_ms}", jitter_ms: 25, kinds: [state]}
sweep: {latency_ms: [0, 50, 100, 200, 300, 500]}
repetitions: 3
magnitude: latency_ms
metrics: [final_formation_spread, leader_tracking_error_final, min_clearance, max_dv]
