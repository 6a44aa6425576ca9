"""An rclpy node of our own, spun in a thread of its own, for the ROS 2 world, the live view,
`fleet ros2-sim` and the orchestrator's stopper (rclpy is imported in `ros2/` and, for one
wait, that stopper only).

rclpy is the optional extra `[ros2]`: `ros2_missing()` says, in one line, what is not installed,
and `ros2_security_problem()` why ROS 2 security asked for in the environment (`ROS_SECURITY_*`)
cannot be had here, both before anything starts. The node has its own context (the domain id given, or the
environment's `ROS_DOMAIN_ID`) and leaves the process's signals alone: the fleet's processes
handle SIGINT and SIGTERM themselves (every end of a run stops the robots first).
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from protocol.scenario.spec import Ros2Spec

EXTRA_HINT = "pip install -e '.[ros2]' (ROS 2's Python packages from PyPI)"
_NEEDED = ("rclpy", "geometry_msgs", "nav_msgs", "sensor_msgs", "visualization_msgs")
BASE_FRAME = "base_footprint"
"""The child frame of a robot's odometry and the frame of its velocity commands (REP-120)."""
STOPPER_PREFIX = "fleet_stopper"
"""The orchestrator's node of a ROS 2 run (`node_name(STOPPER_PREFIX, run)`), a publisher on
every robot's command topic: the second stopper (`orchestrator.run.ros2_stop`)."""
SECURITY_PREFIX = "ROS_SECURITY_"
SECURITY_HINT = "docs/fleet.md#what-ros-2-does-not-protect"
PROBE_TIMEOUT_S = 30.0
_PROBE = """
import sys
import rclpy
from rclpy.signals import SignalHandlerOptions
context = rclpy.Context()
try:
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    rclpy.create_node("fleet_security_probe", context=context).destroy_node()
except Exception as err:
    print(rclpy.get_rmw_implementation_identifier(), str(err) or type(err).__name__)
    sys.exit(1)
finally:
    context.try_shutdown()
"""


def ros2_missing() -> str | None:
    """None if the ROS 2 packages import, else one line naming the extra to install."""
    absent = [name for name in _NEEDED if _absent(name)]
    if absent:
        return f"ROS 2 is not installed here (no {', '.join(absent)}): {EXTRA_HINT}"
    return None


def ros2_security_problem(environ: Mapping[str, str] | None = None,
                          probe: Callable[[Mapping[str, str]], str | None] | None = None
                          ) -> str | None:
    """None if the environment (default: this process's) asks nothing of ROS 2 security (no
    `ROS_SECURITY_*` variable) or asks what ROS 2 here gives; else one line saying why not.
    Call it once `ros2_missing()` is None.

    No rmw says whether it has security plugins, so the middleware is asked: a node is made
    in a child process (`probe`) and its refusal is the answer (the PyPI build of Fast DDS:
    "This Fast DDS version doesn't have the security libraries"). Refused too, as ROS 2 would
    run the topics without security while the user believes otherwise: any `ROS_SECURITY_*`
    without `ROS_SECURITY_ENABLE=true` (ROS 2 ignores the rest), `ROS_SECURITY_ENABLE=true`
    without `ROS_SECURITY_STRATEGY=Enforce` (the default, Permissive, runs a node whose enclave
    is not found without security, silently), and a keystore without the enclave. A node that
    is made with Enforce and the enclave was given the enclave's certificates by rcl, or rcl
    would have failed: that is the case that runs."""
    env = os.environ if environ is None else environ
    asked = sorted(k for k in env if k.startswith(SECURITY_PREFIX))
    if not asked:
        return None
    probe = probe or _probe_node
    problem = _security_settings_problem(env, asked)
    if problem is None:
        problem = probe(env)
    else:       # the settings are incomplete: say first if security cannot be had at all
        with tempfile.TemporaryDirectory(prefix="fleet-keystore-") as keystore:
            (Path(keystore) / "enclaves" / "probe").mkdir(parents=True)
            unsupported = probe({**env, "ROS_SECURITY_ENABLE": "true",
                                 "ROS_SECURITY_STRATEGY": "Enforce",
                                 "ROS_SECURITY_KEYSTORE": keystore,
                                 "ROS_SECURITY_ENCLAVE_OVERRIDE": "/probe"})
        if unsupported is not None and unsupported.startswith(NO_PLUGINS):
            problem = unsupported
    return None if problem is None else \
        f"{problem} (unset {', '.join(asked)}, or see {SECURITY_HINT})"


def _security_settings_problem(env: Mapping[str, str], asked: list[str]) -> str | None:
    """What in the `ROS_SECURITY_*` variables would leave the topics without security."""
    if env.get("ROS_SECURITY_ENABLE") != "true":
        return (f"{', '.join(asked)} set without ROS_SECURITY_ENABLE=true: ROS 2 would run "
                "its topics without security")
    if env.get("ROS_SECURITY_STRATEGY") != "Enforce":
        return ("ROS_SECURITY_ENABLE=true without ROS_SECURITY_STRATEGY=Enforce: ROS 2 would "
                "run a node whose enclave it does not find without security, silently")
    keystore = env.get("ROS_SECURITY_KEYSTORE", "")
    if not keystore:
        return "ROS_SECURITY_STRATEGY=Enforce needs ROS_SECURITY_KEYSTORE (the keystore)"
    enclave = env.get("ROS_SECURITY_ENCLAVE_OVERRIDE") or "/"
    folder = Path(keystore) / "enclaves" / enclave.strip("/")
    if not folder.is_dir():
        return (f"no enclave {enclave} in the keystore ({folder} is not a folder; `ros2 "
                f"security create_enclave {keystore} {enclave}` makes it)")
    return None


NO_PLUGINS = "ROS 2 here cannot honour ROS_SECURITY_*"


def _probe_node(env: Mapping[str, str]) -> str | None:
    """None if rclpy makes a node with this environment (in a child process), else why not."""
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=dict(env), text=True,
                              capture_output=True, timeout=PROBE_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        return f"a ROS 2 node with these settings was not made in {PROBE_TIMEOUT_S:g} s"
    if done.returncode == 0:
        return None
    rmw, _, said = done.stdout.strip().partition(" ")
    if "security libraries" in said or "security support" in said:
        return (f"{NO_PLUGINS}: its middleware ({rmw}) has no DDS security plugins, as the "
                "PyPI build of Fast DDS has none")
    first = said.splitlines()[0] if said else f"exit code {done.returncode}"
    return (f"a ROS 2 node with these security settings could not be made ({rmw or 'rclpy'}: "
            f"{first})")


def _absent(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is None
    except ValueError:           # in sys.modules as None: blocked
        return True


def node_name(prefix: str, run: str) -> str:
    """A valid ROS 2 node name from a prefix and a run id."""
    return re.sub(r"[^A-Za-z0-9_]", "_", f"{prefix}_{run}")[:200]


def qos(spec: Ros2Spec) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    reliability = (ReliabilityPolicy.RELIABLE if spec.reliability == "reliable"
                   else ReliabilityPolicy.BEST_EFFORT)
    return QoSProfile(depth=spec.depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=reliability, durability=DurabilityPolicy.VOLATILE)


class Ros2Node:
    """rclpy's context, one node and an executor spinning it in a daemon thread."""

    def __init__(self, name: str, domain_id: int | None) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, name="ros2", daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException, ShutdownException
        try:
            self.executor.spin()
        except (ExternalShutdownException, ShutdownException):
            pass

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()
        self.thread.join(timeout=2.0)
