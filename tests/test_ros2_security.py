"""ROS 2 security asked for in the environment (`ROS_SECURITY_*`) is honoured or refused, never
ignored: where ROS 2 cannot give it (the PyPI build of Fast DDS has no security plugins) or the
settings would leave the topics open, `fleet run --world ros2` and `fleet ros2-sim` stop before
anything starts, with one line and exit code 2 (`ros2.node.ros2_security_problem`).
`--secure` with `--world ros2` says that it covers the fleet's own Zenoh sessions only.

The settings are checked without ROS 2 (a probe stands in for the middleware); the commands run
in a loopback-only network namespace, as every ROS 2 test does."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import CONFIGS, ROOT
from netns import why_not_available
from test_ros2 import _stop, ns  # noqa: F401

from ros2.node import NO_PLUGINS, ros2_missing, ros2_security_problem

_NO_NETNS = why_not_available()
needs_ros2 = pytest.mark.skipif(ros2_missing() is not None or _NO_NETNS is not None,
                                reason=f"{ros2_missing() or _NO_NETNS}")
CONFIG = CONFIGS / "paper-4-agents.yaml"


def _keystore(tmp_path: Path, enclave: str = "fleet") -> Path:
    """A keystore with one (empty) enclave: enough for rcl to look for certificates in it."""
    keystore = tmp_path / "keystore"
    (keystore / "enclaves" / enclave).mkdir(parents=True)
    return keystore


def _sros2(keystore: Path) -> dict[str, str]:
    """What the SROS2 tutorial sets, with one enclave for every node of the fleet."""
    return {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce",
            "ROS_SECURITY_KEYSTORE": str(keystore), "ROS_SECURITY_ENCLAVE_OVERRIDE": "/fleet"}


class Probe:
    """A middleware that answers as told, and remembers what it was asked."""

    def __init__(self, answer: str | None) -> None:
        self.answer = answer
        self.asked: list[dict[str, str]] = []

    def __call__(self, env) -> str | None:
        self.asked.append(dict(env))
        return self.answer


def test_no_security_variable_asks_nothing() -> None:
    probe = Probe("never asked")
    assert ros2_security_problem({"ROS_DOMAIN_ID": "7"}, probe) is None
    assert probe.asked == []


def test_complete_settings_run_where_the_middleware_takes_them(tmp_path) -> None:
    """Enforce, a keystore and its enclave, and a middleware that makes the node: honoured
    (the node was made with the user's own environment)."""
    env = _sros2(_keystore(tmp_path))
    probe = Probe(None)
    assert ros2_security_problem(env, probe) is None
    assert probe.asked == [env]


def test_the_middleware_refusal_is_said(tmp_path) -> None:
    env = _sros2(_keystore(tmp_path))
    problem = ros2_security_problem(env, Probe(f"{NO_PLUGINS}: no plugins here"))
    assert problem is not None and problem.startswith(f"{NO_PLUGINS}: no plugins here")
    assert "unset ROS_SECURITY_ENABLE, ROS_SECURITY_ENCLAVE_OVERRIDE" in problem


@pytest.mark.parametrize("change, said", [
    ({"ROS_SECURITY_ENABLE": None}, "set without ROS_SECURITY_ENABLE=true"),
    ({"ROS_SECURITY_ENABLE": "1"}, "set without ROS_SECURITY_ENABLE=true"),
    ({"ROS_SECURITY_STRATEGY": None}, "without ROS_SECURITY_STRATEGY=Enforce"),
    ({"ROS_SECURITY_STRATEGY": "Permissive"}, "without ROS_SECURITY_STRATEGY=Enforce"),
    ({"ROS_SECURITY_KEYSTORE": None}, "needs ROS_SECURITY_KEYSTORE"),
    ({"ROS_SECURITY_ENCLAVE_OVERRIDE": "/robots"}, "no enclave /robots in the keystore"),
])
def test_settings_that_would_leave_the_topics_open_are_refused(tmp_path, change, said) -> None:
    """Where security can be had (the probe of a throwaway enclave is not refused for want of
    plugins), incomplete settings are refused for what they lack; the user's own settings are
    never tried."""
    env = {k: v for k, v in {**_sros2(_keystore(tmp_path)), **change}.items() if v is not None}
    probe = Probe("a throwaway enclave has no certificates")
    problem = ros2_security_problem(env, probe)
    assert problem is not None and said in problem, problem
    assert [asked["ROS_SECURITY_ENCLAVE_OVERRIDE"] for asked in probe.asked] == ["/probe"]


def test_where_security_cannot_be_had_that_is_said_first() -> None:
    """`ROS_SECURITY_ENABLE=true` alone on a middleware without plugins: the answer is the
    middleware's, not what the settings lack."""
    problem = ros2_security_problem({"ROS_SECURITY_ENABLE": "true"},
                                    Probe(f"{NO_PLUGINS}: none"))
    assert problem is not None and problem.startswith(f"{NO_PLUGINS}: none"), problem


# --- the commands, on this machine's ROS 2 (the PyPI wheels) ------------------------------------

def _in_namespace(name: str, argv: list[str], env: dict[str, str], timeout: float
                  ) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", "netns", "exec", name, *argv], cwd=ROOT, env=env, text=True,
                          capture_output=True, timeout=timeout, check=False)


def _fleet(*args: str) -> list[str]:
    return [sys.executable, "-m", "orchestrator.cli", *args]


COMMANDS = {
    "run": lambda out: _fleet("run", str(CONFIG), "--world", "ros2", "--out", str(out),
                              "--quiet", "--no-figures", "--no-recording", "--start-timeout", "5"),
    "ros2-sim": lambda out: _fleet("ros2-sim", str(CONFIG), "--quiet", "--steps", "400"),
}


@needs_ros2
@pytest.mark.parametrize("settings", ["enable-only", "sros2"])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_security_this_ros2_cannot_give_stops_the_command_before_it_starts(
        ns, tmp_path, command, settings) -> None:  # noqa: F811
    """On the PyPI wheels (Fast DDS without security plugins): `ROS_SECURITY_ENABLE=true`
    alone (Permissive: ROS 2 would run without security, silently) and the full SROS2 settings
    with a keystore (the world's node would fail once the run had started) both stop the
    command at once: one line naming the missing plugins, exit 2, no run folder, no process
    left (the namespace is checked empty when the test ends)."""
    extra = {"ROS_SECURITY_ENABLE": "true"} if settings == "enable-only" else \
        _sros2(_keystore(tmp_path))
    out = tmp_path / "run"
    done = _in_namespace(ns.name, COMMANDS[command](out), {**ns.env(), **extra}, timeout=60)
    lines = done.stderr.splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and "no DDS security plugins" in lines[0], done.stderr
    assert lines[0].startswith(f"fleet {command}: error: "), lines[0]
    assert not out.exists()
    assert ns.pids() == []


@needs_ros2
def test_secure_with_a_ros2_world_says_it_covers_the_zenoh_side_only(ns, tmp_path) -> None:  # noqa: F811
    """`--secure --world ros2`: one line says that TLS and the access rules cover the fleet's
    own sessions, not the ROS 2 topics; the run itself goes as any (here against `fleet
    ros2-sim`, 2 s)."""
    data = yaml.safe_load(CONFIG.read_text())
    data["duration"] = 2.0
    config = tmp_path / "paper-4-agents.yaml"
    config.write_text(yaml.safe_dump(data))
    certs = tmp_path / "certs"
    made = subprocess.run(_fleet("certs", str(certs), "--scenario", str(config)), cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=False)
    assert made.returncode == 0, made.stderr
    sim = ns.start(_fleet("ros2-sim", str(config), "--quiet"), stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    done = ns.run(_fleet("run", str(config), "--world", "ros2", "--secure", "--certs",
                         str(certs), "--out", str(tmp_path / "run"), "--quiet", "--no-figures",
                         "--no-recording"), timeout=300)
    _stop(sim)
    assert done.returncode == 0, done.stderr
    notes = [line for line in done.stderr.splitlines() if "Zenoh side only" in line]
    assert len(notes) == 1 and "not the ROS 2 topics" in notes[0], done.stderr
