from __future__ import annotations

import copy
import gc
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


# Python's cyclic garbage collector in the test workers: their heaps hold numba, matplotlib,
# rerun, SciPy and every module the tests import, and each full collection walked all of it
# (150 ms apiece, a tenth of a worker's CPU: `perf` over the whole suite, and gc.callbacks in
# one worker). What is alive once the tests are collected is frozen (never walked again), the
# automatic collections are off, and every COLLECT_EVERY tests the garbage since is collected
# and what survives it frozen too: a cycle lives at most that many tests.
COLLECT_EVERY = 20
_tests_run = 0


def pytest_collection_finish(session) -> None:
    gc.collect()
    gc.freeze()
    gc.disable()


def pytest_runtest_teardown(item, nextitem) -> None:
    global _tests_run
    _tests_run += 1
    if _tests_run % COLLECT_EVERY == 0:
        gc.collect()
        gc.freeze()
