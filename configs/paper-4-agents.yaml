# Paper Sec. 4.1: a 4-agent system tracking a quadrifolium around one column.
# Numbers as printed in the paper. Assumptions (the paper only draws them):
#  - Fig. 2a's graph is taken as the cycle r1-r2-r3-r4-r1 (connected, unit weights a_ij = 1).
#  - The robot-to-robot security distance is the paper's sigma = 0.6 m ("for it and between
#    robots"); the column is a point (the paper gives no diameter).
#  - robot_radius 0.105 m is a TurtleBot3 Burger's footprint, used only to count collisions.
schema: 1
name: paper-4-agents
robots:
  # pose = [x, y, theta] of the wheel-axis centre: q_x(0) = [0, -2, -3, -1],
  # q_y(0) = [0, 1.8, -1, -0.8], q_theta(0) = [0, -0.6, 1.14, 0].
  # z = 1.5 [cos(a), sin(a)] with a = 3pi/2, 2pi, pi/2, pi (relative to the formation centre).
  - {id: r1, pose: [0.0, 0.0, 0.0], z: [0.0, -1.5]}
  - {id: r2, pose: [-2.0, 1.8, -0.6], z: [1.5, 0.0]}
  - {id: r3, pose: [-3.0, -1.0, 1.14], z: [0.0, 1.5]}
  - {id: r4, pose: [-1.0, -0.8, 0.0], z: [-1.5, 0.0]}
leader: r1
graph:
  edges: [[r1, r2], [r2, r3], [r3, r4], [r4, r1]]
gains: {gamma: 1.0, lambda: 0.8, k: 0.1}
control_point_distance: 0.1     # d = 10 cm
dt: 0.025                       # 25 ms sampling
duration: 200.0                 # tau = 200 s
transition_time: 0.8            # t_d
# m(t) = 4 [sin(4 pi t/200) cos(2 pi t/200), sin(4 pi t/200) sin(2 pi t/200)]
reference: {kind: quadrifolium, amplitude: 4.0, period: 200.0}
obstacles:
  - {kind: circle, center: [0.0, -2.0], sigma: 0.6}
robot_security_distance: 0.6
robot_radius: 0.105
controller: {transition: continuous, release: inward, neighbour_velocity: delayed}
sensing: {mode: ideal}
