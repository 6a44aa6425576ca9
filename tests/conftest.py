from __future__ import annotations

import copy
import os
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
# The processes the tests start (several hundred: orchestrators, worlds, launchers, hosts) keep
# the bytecode they compile: with PYTHONDONTWRITEBYTECODE set (as on some CI machines) each of
# them compiled the project's hundred-odd modules from source again, 0.1-0.3 s apiece.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

PAPER_CASES = ["paper-4-agents", "paper-10-agents", "paper-5-polygons", "paper-3-line",
               "paper-3-circle"]


def raw_config(name: str) -> dict:
    return yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())


@pytest.fixture
def raw4() -> dict:
    return copy.deepcopy(raw_config("paper-4-agents"))


def wait_for(condition, timeout: float = 10.0, what: str = "", poll: float = 0.02,
             what_else=None) -> None:
    """Until `condition()` holds, checked every `poll` s; fails after `timeout` s naming `what`
    (and `what_else()`, what is still the case, if given)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            also = f" (still: {what_else()})" if what_else is not None else ""
            raise AssertionError(f"timed out after {timeout} s waiting for {what}{also}")
        time.sleep(poll)
