# Paper Sec. 4.4.2: three real robots on a circle of radius 1.1 m, tau = 70 s.
# Numbers as printed: gains, radius, period, the obstacle at (0.6, -2.0) with sigma 0.55.
# Assumptions:
#  - Initial poses are not given; the robots start near their formation places around m(0).
#  - Offsets negated as in paper-3-line.yaml (the paper's alpha_v = alpha + z in Sec. 4.4;
#    this project uses alpha_v = alpha - z: docs/decisions.md D1). With the followers
#    behind/below the leader, r3 comes within sigma of the obstacle at t = 50.1 s, near when
#    the paper reports the evasion (around 53 s).
#  - Robot-to-robot security distance 0.3 m (not given).
schema: 1
name: paper-3-circle
robots:
  - {id: r1, pose: [1.05, -0.05, 1.5707963267948966], z: [0.0, 0.0]}
  - {id: r2, pose: [0.55, -0.55, 1.5707963267948966], z: [-0.494975, -0.494975]}
  - {id: r3, pose: [1.6, -0.55, 1.5707963267948966], z: [0.494975, -0.494975]}
leader: r1
graph:
  edges: [[r1, r2], [r1, r3], [r2, r3]]
gains: {gamma: 0.8, lambda: 0.8, k: 0.12}
control_point_distance: 0.1
dt: 0.025
duration: 70.0
transition_time: 0.8
# m(t) = 1.1 [cos(2 pi t/70), sin(2 pi t/70)], from (1.1, 0) back to (1.1, 0).
reference: {kind: circle, radius: 1.1, period: 70.0}
obstacles:
  - {kind: circle, center: [0.6, -2.0], sigma: 0.55}
robot_security_distance: 0.3
robot_radius: 0.2
controller: {transition: continuous, release: inward, neighbour_velocity: delayed}
sensing: {mode: ideal}
