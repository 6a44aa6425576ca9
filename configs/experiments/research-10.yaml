# Where the paper's 10-agent case breaks: latency x loss x stale velocity of neighbour states,
# all run long, 3 seeds each (docs/results.md, "Research: paper-10 under latency, loss and
# stale velocity"). The latency's jitter equals the latency (each message is delayed
# U(0, 2 L), mean L), so the seeds differ wherever a fault acts, and the row latency 0, loss 0,
# stale 0 has no fault at all: a fault whose every magnitude is 0 is left out of the run, so
# that row is the true fault-free baseline (every property must pass there). Faults that last
# the whole run leave `reconverges` and the jump check n/a: `formation_holds` judges them.
name: research-10
base: ../paper-10-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
faults:
  - {model: latency, latency_ms: "${latency_ms}", jitter_ms: "${latency_ms}", kinds: [state]}
  - {model: loss, probability: "${loss}", kinds: [state]}
  - {model: stale_velocity, steps: "${stale_steps}", kinds: [state]}
sweep: {latency_ms: [0, 50, 150, 500], loss: [0.0, 0.3, 0.6], stale_steps: [0, 4]}
repetitions: 3
magnitude: latency_ms
map: [latency_ms, loss]
metrics: [final_formation_spread, min_clearance, collisions, max_dv]
