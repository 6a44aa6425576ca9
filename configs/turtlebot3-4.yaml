# Four TurtleBot3 Burgers over ROS 2 (`fleet run configs/turtlebot3-4.yaml --world ros2`): a
# square formation following a slow circle past one column, with the Burger's published
# limits. Stand-in without robots: `fleet ros2-sim configs/turtlebot3-4.yaml`.
#  - Limits: a Burger's top speed is 0.22 m/s and 2.84 rad/s (ROBOTIS e-Manual, specifications).
#    The reference moves at 2 pi 1.2 / 120 = 0.063 m/s, leaving the controller most of the
#    speed for getting into formation and around the column.
#  - robot_radius: the Burger's footprint (138 x 178 mm) is within a 0.105 m circle.
#  - Lay the robots out on the floor at their poses below (x forward, y left, metres, in the
#    frame whose origin is the circle's centre), each facing +y, then switch them on: their
#    odometry starts at zero there, which `odom_origin: start` says.
#  - Each robot runs in its namespace (/tb3_0, ...), as TurtleBot3's multi-robot bringup puts
#    it; TurtleBot3 2.2.6 and later take TwistStamped with `enable_stamped_cmd_vel: true`
#    (Jazzy's default); a Humble or older base takes Twist: set `cmd_vel_type: Twist`.
#  - dt 0.05 s: the fleet commands at 20 Hz, below the Burger's odometry rate (about 30 Hz),
#    so every step has a fresh pose (`odometry_max_age` is 2 dt).
schema: 1
name: turtlebot3-4
robots:
  - {id: tb3_0, pose: [1.2, 0.0, 1.5707963267948966], z: [0.0, 0.0]}
  - {id: tb3_1, pose: [0.6, 0.0, 1.5707963267948966], z: [-0.5, 0.0]}
  - {id: tb3_2, pose: [0.6, -0.5, 1.5707963267948966], z: [-0.5, -0.5]}
  - {id: tb3_3, pose: [1.2, -0.5, 1.5707963267948966], z: [0.0, -0.5]}
leader: tb3_0
graph:
  edges: [[tb3_0, tb3_1], [tb3_1, tb3_2], [tb3_2, tb3_3], [tb3_3, tb3_0]]
gains: {gamma: 0.5, lambda: 0.6, k: 0.3}
control_point_distance: 0.08
dt: 0.05
duration: 150.0
transition_time: 1.0
# m(t) = 1.2 [cos(2 pi t/120), sin(2 pi t/120)]: one lap in 120 s, then a quarter more.
reference: {kind: circle, radius: 1.2, period: 120.0}
obstacles:
  - {kind: circle, center: [-1.2, 0.25], sigma: 0.35, radius: 0.05}
robot_security_distance: 0.3
robot_radius: 0.105
limits: {v_max: 0.22, omega_max: 2.84}
controller: {transition: continuous, release: inward, neighbour_velocity: delayed}
sensing: {mode: ideal}
on_robot_loss: {action: abort}
ros2:
  frame: odom
  namespace: "/{id}"
  odom_topic: odom
  cmd_vel_topic: cmd_vel
  cmd_vel_type: TwistStamped
  odom_origin: start
  reliability: reliable
  depth: 10
  odometry_lost_after: 0.5
