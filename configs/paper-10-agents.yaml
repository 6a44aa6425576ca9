# Paper Sec. 4.2: a 10-agent triangular formation tracking a circle among five columns.
# Numbers as printed in the paper. Assumptions (the paper only draws or omits them):
#  - Fig. 8a's graph is a tree rooted at the leader r1, following the triangle's rows:
#    r1-r2, r1-r3, r2-r4, r2-r5, r3-r6, r4-r7, r5-r8, r6-r9, r6-r10 (unit weights).
#  - The robot-to-robot security distance is not given; 0.4 m is used (below the 0.5 m initial
#    spacing of the line and the 0.71 m between formation neighbours).
#  - The columns are points ("different diameters" are not given).
schema: 1
name: paper-10-agents
robots:
  # q_x(0) = [5, 4, 6, 3.5, 5.5, 7, 3, 4.5, 6.5, 7.5], q_y(0) = 0, q_theta(0) = pi/2.
  - {id: r1, pose: [5.0, 0.0, 1.5707963267948966], z: [0.0, 1.0]}
  - {id: r2, pose: [4.0, 0.0, 1.5707963267948966], z: [-0.5, 0.5]}
  - {id: r3, pose: [6.0, 0.0, 1.5707963267948966], z: [0.5, 0.5]}
  - {id: r4, pose: [3.5, 0.0, 1.5707963267948966], z: [-1.0, 0.0]}
  - {id: r5, pose: [5.5, 0.0, 1.5707963267948966], z: [0.0, 0.0]}
  - {id: r6, pose: [7.0, 0.0, 1.5707963267948966], z: [1.0, 0.0]}
  - {id: r7, pose: [3.0, 0.0, 1.5707963267948966], z: [-1.5, -0.5]}
  - {id: r8, pose: [4.5, 0.0, 1.5707963267948966], z: [-0.5, -0.5]}
  - {id: r9, pose: [6.5, 0.0, 1.5707963267948966], z: [0.5, -0.5]}
  - {id: r10, pose: [7.5, 0.0, 1.5707963267948966], z: [1.5, -0.5]}
leader: r1
graph:
  edges: [[r1, r2], [r1, r3], [r2, r4], [r2, r5], [r3, r6], [r4, r7], [r5, r8], [r6, r9],
          [r6, r10]]
gains: {gamma: 1.0, lambda: 0.85, k: 0.35}
control_point_distance: 0.1
dt: 0.025
duration: 180.0
transition_time: 0.8
# m(t) = [5 cos(2 pi t/180), 5 sin(2 pi t/180)]; m(180) = (5, 0).
reference: {kind: circle, radius: 5.0, period: 180.0}
obstacles:
  - {kind: circle, center: [-3.5, -2.5], sigma: 0.4}
  - {kind: circle, center: [-6.0, -2.5], sigma: 0.4}
  - {kind: circle, center: [2.0, 2.5], sigma: 0.5}
  - {kind: circle, center: [0.0, -5.8], sigma: 0.5}
  - {kind: circle, center: [-1.0, 5.3], sigma: 0.6}
robot_security_distance: 0.4
robot_radius: 0.105
controller: {transition: continuous, release: inward, neighbour_velocity: delayed}
sensing: {mode: ideal}
