# Paper Sec. 4.4.1: three real robots (a Pioneer 3DX leader, two TurtleBot 2) on a line.
# Numbers as printed: gains, d, dt, the obstacle, the final point (1.1, 2) and tau = 30 s.
# Assumptions:
#  - The start of the line and the initial poses are not given; the line starts at (-0.7, -2.0)
#    so that r3 passes the obstacle late in the run, as in Figs. 16-18, and the robots start
#    near their places in the formation, roughly facing along the line.
#  - Offsets: Sec. 4.4 prints z_2 = 0.7 [cos(pi/4), cos(pi/4)], z_3 = 0.7 [cos(3pi/4),
#    sin(3pi/4)] "with respect to the leader", with alpha_v = alpha + z (eq. 26). This project
#    uses alpha_v = alpha - z (docs/decisions.md D1), so the same physical triangle is written with
#    negated offsets: the followers sit behind the leader, as in the experiment's snapshots.
#  - Robot-to-robot security distance 0.3 m (not given; below the 0.7 m leader spacing).
#  - The run lasts 45 s (the reference is at rest from 30 s) so the final point is reached.
schema: 1
name: paper-3-line
robots:
  - {id: r1, pose: [-0.8, -2.1, 1.1], z: [0.0, 0.0]}
  - {id: r2, pose: [-1.25, -2.55, 1.0], z: [-0.494975, -0.494975]}
  - {id: r3, pose: [-0.25, -2.6, 1.3], z: [0.494975, -0.494975]}
leader: r1
graph:
  edges: [[r1, r2], [r1, r3], [r2, r3]]   # "each robot has communication with the other two"
gains: {gamma: 0.8, lambda: 0.8, k: 0.12}
control_point_distance: 0.1
dt: 0.025
duration: 45.0
transition_time: 0.8
# x = (p_x0 - p_xtau)(1 + cos(pi t/tau))/2 + p_xtau, y on the line through both points.
reference: {kind: cosine_line, start: [-0.7, -2.0], end: [1.1, 2.0], period: 30.0}
obstacles:
  - {kind: circle, center: [0.91, 0.12], sigma: 0.4}
robot_security_distance: 0.3
robot_radius: 0.2
controller: {transition: continuous, release: inward, neighbour_velocity: delayed}
sensing: {mode: ideal}
