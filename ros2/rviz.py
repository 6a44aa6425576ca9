"""An RViz 2 configuration of a scenario's fleet (`fleet rviz CONFIG`; the shipped
`configs/rviz/fleet.rviz` is the one of `configs/turtlebot3-4.yaml`).

It shows what `--ros2-publish` sends (`ros2.live_view`: every robot's odometry, control point
and virtual agent, the reference path, and the markers of the obstacles, their security
regions, the bodies, the control points' security circles and the communication graph) and,
in a group of its own, the robots' own odometry (what `fleet ros2-sim` or the robots publish).
Every one of those messages is stamped in the scenario's `ros2.frame`, which is RViz's fixed
frame here: nothing needs a transform, so the view works without TF (no `tf2_msgs` wheel is on
PyPI for the fleet to broadcast one). The robots' own odometry is shown only where it is in the
fleet's frame (`ros2.odom_origin` [0, 0, 0]); with `start` each robot's odometry frame has its
origin where it was switched on, so the group is there but off.

Each subscription takes the scenario's QoS (`ros2.reliability`, `ros2.depth`, volatile): a
reliable RViz subscription would not match a best-effort publisher. Pure: no rclpy here.
"""

from __future__ import annotations

from typing import Any

from model.reference import evaluate
from protocol.scenario.spec import CircleObstacle, Ros2Spec, Scenario

PREFIX = "/fleet"
"""What `--ros2-publish` publishes under (`ros2.live_view.PREFIX`)."""
PIXELS_PER_METRE_MAX = 400.0
VIEW_PIXELS = 800.0
"""The top-down view's scale puts the scenario's extent in about this many pixels."""
ODOMETRY_COLOUR = "25; 102; 230"
CONTROL_POINT_COLOUR = "26; 179; 77"
VIRTUAL_AGENT_COLOUR = "148; 103; 189"
OWN_ODOMETRY_COLOUR = "230; 128; 25"
"""RViz's colours ("R; G; B"): the markers' blue bodies and green security circles beside the
arrows and points of the same robots."""


def fleet_topics(s: Scenario) -> list[str]:
    """The topics `--ros2-publish` sends, in the order the view lists them."""
    return [f"{PREFIX}/markers", f"{PREFIX}/reference",
            *(f"{PREFIX}/{rid}/{name}" for rid in s.robot_ids
              for name in ("odom", "control_point", "virtual_agent"))]


def _topic(name: str, spec: Ros2Spec) -> dict[str, Any]:
    return {"Depth": spec.depth, "Durability Policy": "Volatile", "Filter size": 10,
            "History Policy": "Keep Last",
            "Reliability Policy": "Reliable" if spec.reliability == "reliable" else "Best Effort",
            "Value": name}


def _odometry(name: str, topic: str, colour: str, spec: Ros2Spec,
              enabled: bool = True) -> dict[str, Any]:
    return {"Angle Tolerance": 0.0, "Class": "rviz_default_plugins/Odometry",
            "Covariance": {"Orientation": {"Value": False}, "Position": {"Value": False},
                           "Value": False},
            "Enabled": enabled, "Keep": 1, "Name": name, "Position Tolerance": 0.0,
            "Shape": {"Alpha": 1, "Axes Length": 0.3, "Axes Radius": 0.03, "Color": colour,
                      "Head Length": 0.06, "Head Radius": 0.05, "Shaft Length": 0.15,
                      "Shaft Radius": 0.02, "Value": "Arrow"},
            "Topic": _topic(topic, spec), "Value": enabled}


def _point(name: str, topic: str, colour: str, radius: float, spec: Ros2Spec
           ) -> dict[str, Any]:
    return {"Alpha": 1, "Class": "rviz_default_plugins/PointStamped", "Color": colour,
            "Enabled": True, "History Length": 1, "Name": name, "Radius": radius,
            "Topic": _topic(topic, spec), "Value": True}


def _extent(s: Scenario) -> tuple[float, float, float]:
    """The centre (x, y) and the larger side of what the scenario places [m]."""
    points = [r.pose[:2] for r in s.robots]
    for o in s.obstacles:
        if isinstance(o, CircleObstacle):
            r = o.radius + o.sigma
            points += [(o.center[0] - r, o.center[1] - r), (o.center[0] + r, o.center[1] + r)]
        else:
            points += list(o.vertices)
    steps = max(1, min(s.steps, 400))
    points += [evaluate(s.reference, s.duration * k / steps)[0] for k in range(steps + 1)]
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    side = max(max(xs) - min(xs), max(ys) - min(ys), 1.0)
    return (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2, side


def rviz_config(s: Scenario, spec: Ros2Spec) -> dict[str, Any]:
    """The configuration of the fleet of `s` (its `ros2` section `spec`), as RViz 2 reads it
    (YAML; `rviz_yaml` writes it)."""
    robots = [{"Class": "rviz_common/Group", "Enabled": True, "Name": rid, "Value": True,
               "Displays": [
                   _odometry("odometry", f"{PREFIX}/{rid}/odom", ODOMETRY_COLOUR, spec),
                   _point("control point", f"{PREFIX}/{rid}/control_point",
                          CONTROL_POINT_COLOUR, 0.03, spec),
                   _point("virtual agent", f"{PREFIX}/{rid}/virtual_agent",
                          VIRTUAL_AGENT_COLOUR, 0.02, spec)]}
              for rid in s.robot_ids]
    in_fleet_frame = all(tuple(r.odom_origin) == (0.0, 0.0, 0.0) for _, r in spec.robots)
    own = [_odometry(rid, r.odom_topic, OWN_ODOMETRY_COLOUR, spec, in_fleet_frame)
           for rid, r in spec.robots]
    displays = [
        {"Alpha": 0.5, "Cell Size": 0.5, "Class": "rviz_default_plugins/Grid",
         "Color": "160; 160; 164", "Enabled": True, "Line Style": {"Line Width": 0.03,
                                                                   "Value": "Lines"},
         "Name": "Grid", "Normal Cell Count": 0, "Offset": {"X": 0, "Y": 0, "Z": 0},
         "Plane": "XY", "Plane Cell Count": 40, "Reference Frame": "<Fixed Frame>",
         "Value": True},
        {"Class": "rviz_default_plugins/MarkerArray", "Enabled": True,
         "Name": "obstacles, security regions, bodies, graph", "Namespaces": {},
         "Topic": _topic(f"{PREFIX}/markers", spec), "Value": True},
        {"Alpha": 1, "Buffer Length": 1, "Class": "rviz_default_plugins/Path",
         "Color": "160; 160; 160", "Enabled": True, "Head Diameter": 0.3, "Head Length": 0.2,
         "Length": 0.3, "Line Style": "Lines", "Line Width": 0.03, "Name": "reference m(t)",
         "Offset": {"X": 0, "Y": 0, "Z": 0}, "Pose Color": "255; 85; 255",
         "Pose Style": "None", "Radius": 0.03, "Shaft Diameter": 0.1, "Shaft Length": 0.1,
         "Topic": _topic(f"{PREFIX}/reference", spec), "Value": True},
        {"Class": "rviz_common/Group", "Enabled": True, "Name": "robots (--ros2-publish)",
         "Value": True, "Displays": robots},
        {"Class": "rviz_common/Group", "Enabled": in_fleet_frame,
         "Name": "robots' own odometry (fleet ros2-sim, or the robots)",
         "Value": in_fleet_frame, "Displays": own}]
    x, y, side = _extent(s)
    return {
        "Panels": [{"Class": "rviz_common/Displays", "Help Height": 0, "Name": "Displays",
                    "Property Tree Widget": {"Expanded": ["/robots (--ros2-publish)1"],
                                             "Splitter Ratio": 0.6},
                    "Tree Height": 600}],
        "Visualization Manager": {
            "Class": "", "Displays": displays, "Enabled": True,
            "Global Options": {"Background Color": "48; 48; 48", "Fixed Frame": spec.frame,
                               "Frame Rate": 30},
            "Name": "root",
            "Tools": [{"Class": "rviz_default_plugins/Interact", "Hide Inactive Objects": True},
                      {"Class": "rviz_default_plugins/MoveCamera"},
                      {"Class": "rviz_default_plugins/Measure", "Line color": "128; 128; 0"}],
            "Transformation": {"Current": {"Class": "rviz_default_plugins/TF"}},
            "Value": True,
            "Views": {"Current": {"Angle": 0, "Class": "rviz_default_plugins/TopDownOrtho",
                                  "Enable Stereo Rendering": {"Value": False},
                                  "Invert Z Axis": False, "Name": "Current View",
                                  "Near Clip Distance": 0.01,
                                  "Scale": round(min(PIXELS_PER_METRE_MAX,
                                                     VIEW_PIXELS / (1.3 * side)), 1),
                                  "Target Frame": "<Fixed Frame>", "Value": "TopDownOrtho",
                                  "X": round(x, 3), "Y": round(y, 3)},
                      "Saved": None}},
        "Window Geometry": {"Displays": {"collapsed": False}, "Height": 900,
                            "Hide Left Dock": False, "Hide Right Dock": True, "Width": 1400}}


def rviz_yaml(s: Scenario, spec: Ros2Spec) -> str:
    """`rviz_config` as the text of an .rviz file."""
    import yaml
    return (f"# RViz 2 view of the fleet of {s.name} (`fleet rviz`); open with "
            f"`rviz2 -d FILE`.\n" + yaml.safe_dump(rviz_config(s, spec), sort_keys=False,
                                                   width=100))


def named_topics(config: dict[str, Any]) -> tuple[list[str], str]:
    """Every topic an RViz configuration names (its displays' `Topic: Value`, in groups too)
    and its fixed frame."""
    topics: list[str] = []

    def walk(displays: list[dict[str, Any]]) -> None:
        for d in displays:
            if isinstance(d.get("Topic"), dict):
                topics.append(d["Topic"]["Value"])
            walk(d.get("Displays", []))
    manager = config["Visualization Manager"]
    walk(manager["Displays"])
    return topics, manager["Global Options"]["Fixed Frame"]
