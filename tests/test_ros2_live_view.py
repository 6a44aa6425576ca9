"""The fleet seen from ROS 2 (`ros2/live_view.py`, `ros2/rviz.py`): the shipped RViz
configuration is the one `fleet rviz` writes, every topic it names is published in its fixed
frame (by `fleet sim --ros2-publish` and `fleet ros2-sim`, inside a loopback-only namespace),
and the ROS 2 markers draw the obstacles' security regions with the very points the Rerun
view draws."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, ROOT, wait_for
from netns import why_not_available
from test_ros2 import LISTENER, _fleet, _stop, ns  # noqa: F401
from watched_run import WatchedRun
from protocol.scenario.loading import load_scenario
from protocol.scenario.sections.ros2 import ros2_of
from ros2.node import ros2_missing
from ros2.rviz import fleet_topics, named_topics, rviz_yaml

SHIPPED = CONFIGS / "rviz" / "fleet.rviz"
SHIPPED_FOR = CONFIGS / "turtlebot3-4.yaml"
needs_ros2 = pytest.mark.skipif(ros2_missing() is not None, reason=f"{ros2_missing()}")


def test_the_shipped_rviz_config_is_the_one_fleet_rviz_writes() -> None:
    s = load_scenario(SHIPPED_FOR)
    assert SHIPPED.read_text() == rviz_yaml(s, ros2_of(s)), \
        f"regenerate it: fleet rviz {SHIPPED_FOR.relative_to(ROOT)} --out " \
        f"{SHIPPED.relative_to(ROOT)}"
    topics, frame = named_topics(yaml.safe_load(SHIPPED.read_text()))
    assert frame == ros2_of(s).frame == "odom"
    own = [r.odom_topic for _, r in ros2_of(s).robots]
    assert topics == [*fleet_topics(s), *own]


@needs_ros2
@pytest.mark.parametrize("name", ["paper-5-polygons", "turtlebot3-4"])
def test_rerun_and_ros2_draw_one_obstacle_outline(name) -> None:
    """The ROS 2 markers' security regions (polygons with rounded corners, circles) are the
    points of the Rerun view's outline (`orchestrator.outputs.scene.security_outline`)."""
    from builtin_interfaces.msg import Time
    from orchestrator.outputs.scene import security_outline
    from protocol.scenario.geometry import obstacle_distance
    from ros2.live_view import FleetPublisher

    class Node:             # publishers are not needed to build the markers
        def create_publisher(self, *_: object) -> None:
            return None
    s = load_scenario(CONFIGS / f"{name}.yaml")
    pose = np.array([r.pose for r in s.robots], dtype=float)
    markers = FleetPublisher(s, Node())._markers(pose, pose[:, :2], Time()).markers
    drawn = {m.id: [(p.x, p.y) for p in m.points] for m in markers if m.ns == "obstacle_security"}
    assert sorted(drawn) == list(range(len(s.obstacles))) and s.obstacles
    for j, o in enumerate(s.obstacles):
        rerun = security_outline(o)
        assert np.array_equal(np.array(drawn[j]), rerun), o
        assert np.array_equal(rerun[0], rerun[-1]) and len(rerun) > 20    # closed
        assert [obstacle_distance(o, tuple(p)) for p in rerun] == \
            pytest.approx([o.sigma] * len(rerun), abs=1e-12)      # on the sigma boundary


_NO_NETNS = why_not_available()


@needs_ros2
@pytest.mark.skipif(_NO_NETNS is not None, reason=f"{_NO_NETNS}")
def test_every_topic_and_frame_the_rviz_config_names_is_published(ns, tmp_path) -> None:  # noqa: F811
    """`fleet sim --ros2-publish` (a run of the shipped config's scenario) and `fleet ros2-sim`
    (the robots' own odometry) publish every topic the shipped RViz configuration names, every
    message in its fixed frame: it needs no TF."""
    topics, frame = named_topics(yaml.safe_load(SHIPPED.read_text()))
    reader = WatchedRun(ns.start([sys.executable, str(LISTENER), str(SHIPPED_FOR), "rviz",
                                  str(SHIPPED)], stdout=subprocess.PIPE,
                                 stderr=subprocess.DEVNULL, text=True))
    reader.wait_for_line("^listening", "the reader's subscriptions", timeout=60)
    stand_in = ns.start(_fleet("ros2-sim", str(SHIPPED_FOR), "--quiet"),
                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    done = ns.run(_fleet("sim", str(SHIPPED_FOR), "--set", "duration=3", "--ros2-publish",
                         "10", "--out", str(tmp_path / "run"), "--quiet", "--no-figures",
                         "--no-recording"))
    assert done.returncode == 0, done.stderr

    def heard() -> dict[str, set[str]]:
        out: dict[str, set[str]] = {}
        for line in list(reader.lines):
            if line.startswith("{"):
                message = json.loads(line)
                out.setdefault(message["topic"], set()).update(message["frames"])
        return out
    wait_for(lambda: set(topics) <= set(heard()), 15, "every topic the RViz config names")
    _stop(stand_in)
    _stop(reader.proc)
    frames = heard()
    assert {topic: frames[topic] for topic in topics} == {topic: {frame} for topic in topics}
