"""A network namespace with only loopback, for the bench scripts that run ROS 2 (DDS discovery
is multicast: inside it nothing leaves the machine). Needs root and iproute2."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class LoopbackNamespace:
    """The namespace (made on enter, removed on exit with every process left in it) and a
    random ROS domain id for what runs in it."""

    def __init__(self) -> None:
        self.name = f"flbench{os.getpid()}"
        self.env = {**os.environ, "ROS_DOMAIN_ID": str(random.randrange(1, 100)),
                    "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "PYTHONPATH": str(ROOT)}

    def __enter__(self) -> "LoopbackNamespace":
        subprocess.run(["ip", "netns", "add", self.name], check=True)
        subprocess.run(["ip", "-n", self.name, "link", "set", "lo", "up"], check=True)
        return self

    @staticmethod
    def fleet(*args: str) -> list[str]:
        """`fleet ARGS...`, for `start` and `run`."""
        return [sys.executable, "-m", "orchestrator.cli", *args]

    def start(self, argv: list[str]) -> subprocess.Popen:
        """ARGV inside the namespace, in a session of its own, its output dropped."""
        return subprocess.Popen(["ip", "netns", "exec", self.name, *argv], cwd=ROOT,
                                env=self.env, start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def run(self, argv: list[str], timeout: float = 3600) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", self.name, *argv], cwd=ROOT,
                              env=self.env, capture_output=True, text=True, timeout=timeout)

    @staticmethod
    def stop(proc: subprocess.Popen) -> None:
        """SIGTERM to the process's session, SIGKILL if it has not gone in 30 s."""
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()

    def __exit__(self, *exc: object) -> None:
        for pid in subprocess.run(["ip", "netns", "pids", self.name], capture_output=True,
                                  text=True).stdout.split():
            os.kill(int(pid), signal.SIGKILL)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)
