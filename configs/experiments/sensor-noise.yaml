# Extra Gaussian noise on every range reading (the obstacle offset a robot senses), 0-0.2 m per
# coordinate, on the 10-agent case where every robot has to avoid: how much of the security
# distance sigma = 0.25 m the noise eats. Odometry (the pose) stays exact.
name: sensor-noise
base: ../paper-10-agents.yaml
engine: sim        # in-process: equal to the lockstep fleet, many times faster
faults:
  - {model: sensor, noise_std_m: "${noise_std_m}"}
sweep: {noise_std_m: [0.0, 0.02, 0.05, 0.1, 0.2]}
repetitions: 3
magnitude: noise_std_m
metrics: [min_clearance, collisions, final_formation_spread, max_dw]
