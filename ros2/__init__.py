"""ROS 2 in one home: everything of the fleet that speaks to ROS 2, and nothing else does.

- the world's ROS 2 backend (`fleet run --world ros2`): `bodies.py` (`Ros2Bodies`: each
  robot's pose its newest odometry, each command its velocity command), `trust.py` (what the
  world believes of an odometry and of who commands a robot; pure), `scans.py` (the robots'
  own `LaserScan`s) and `node.py` (an rclpy node of our own, and the checks that ROS 2 is
  installed and its security settings can be honoured);
- the live view (`--ros2-publish`): `live_view.py`, the fleet's steps as topics and markers
  for RViz or Foxglove, and `rviz.py`, the RViz 2 configuration that shows them (`fleet rviz`;
  `configs/rviz/fleet.rviz`);
- the robots' stand-in (`fleet ros2-sim`): `stand_in.py`;
- the pure conversions: `frames.py` (poses, frames and stamps) and `cdr.py` (the wire bytes
  of odometry and commands, without rclpy's message classes).

rclpy is the optional extra `[ros2]` and is imported only inside functions, so importing this
package costs nothing without it. Its floor: it imports `faults/`, `protocol/` and `model/`,
never `world/`, `agent/`, `engine/` or `orchestrator/` (which import it).
"""
