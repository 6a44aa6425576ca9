# Paper Sec. 4.3: five robots, three unknown convex polygons, a simulated range finder.
# Numbers as printed: sigma = 0.25, leader r3, ring graph, pentagon formation, the line from
# (4, 7) to (11, -2) in 7 s then one sinusoidal cycle to (15, -2) from 7 to 11 s.
# Assumptions (only drawn in Fig. 14, or not given):
#  - Polygons: a pentagon of circumradius 0.7 m straddling the reference line (the leader's
#    reference "trespasses" it), a quadrilateral to the right of the line's first half and a
#    triangle to the left of its second half.
#  - Pentagon offsets z_i = 0.6 [cos(pi/2 + 2 pi (i-1)/5), sin(...)]; the sinusoid's amplitude
#    is 1 m; gains are those of Sec. 4.2 (the section gives none); initial poses "arbitrary".
#  - Range finder: 360 beams, 3 m range, 5 mm range noise, seed 1.
schema: 1
name: paper-5-polygons
robots:
  - {id: r1, pose: [3.2, 7.6, 0.0], z: [0.0, 0.6]}
  - {id: r2, pose: [3.5, 6.2, 0.5], z: [-0.570634, 0.185410]}
  - {id: r3, pose: [4.0, 7.0, -0.9], z: [-0.352671, -0.485410]}
  - {id: r4, pose: [4.6, 7.8, -1.5], z: [0.352671, -0.485410]}
  - {id: r5, pose: [4.9, 6.4, -0.5], z: [0.570634, 0.185410]}
leader: r3
graph:
  edges: [[r1, r2], [r2, r3], [r3, r4], [r4, r5], [r5, r1]]
gains: {gamma: 1.0, lambda: 0.85, k: 0.35}
control_point_distance: 0.1
dt: 0.025
duration: 20.0
transition_time: 0.8
reference: {kind: line_sinusoid, start: [4.0, 7.0], via: [11.0, -2.0], end: [15.0, -2.0],
            line_duration: 7.0, sine_duration: 4.0, amplitude: 1.0}
obstacles:
  - kind: polygon        # pentagon on the reference line
    vertices: [[7.6, 3.3], [6.934, 2.816], [7.189, 2.034], [8.011, 2.034], [8.266, 2.816]]
    sigma: 0.25
  - kind: polygon        # quadrilateral right of the first half
    vertices: [[6.3, 5.2], [7.3, 5.3], [7.2, 6.0], [6.4, 5.9]]
    sigma: 0.25
  - kind: polygon        # triangle left of the second half
    vertices: [[7.7, -1.0], [8.9, -0.9], [8.2, 0.1]]
    sigma: 0.25
robot_security_distance: 0.25
robot_radius: 0.105
controller: {transition: continuous, release: inward, neighbour_velocity: delayed}
sensing: {mode: range_finder, beams: 360, max_range: 3.0, noise_std: 0.005, seed: 1}
